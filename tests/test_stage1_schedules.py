"""Stage 1's schedules: the paper's constant rate is a preset, and an EMA of the weights (ours, a switch)
is what the stage exports and validates."""

from __future__ import annotations

import json

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from walt._conf import config_dir
from walt.models.tokenizer import load_tokenizer
from walt.tasks.tokenizer import trajectory_errors

from helpers import walt_train


def _compose(root, *overrides):
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        return compose("train", overrides=[f"paths.root={root / 'walt-outputs'}", "scale=tiny", *overrides])


def test_the_papers_constant_rate_is_a_preset(tmp_path):
    cfg = _compose(tmp_path, "experiment=walt", "tokenizer/optim=paper")
    assert cfg.tokenizer.optim.lr == 1e-4 and cfg.tokenizer.optim.schedule == "constant"
    assert cfg.tokenizer.optim.warmup_steps == 0 and cfg.tokenizer.ema_decay is None


def test_the_default_is_the_criterions_choice_and_paper_scale_the_papers_constant(tmp_path):
    """The embedded default: warm-up + cosine from 1e-3 with an EMA of 0.99 (stage1_convergence.md);
    scale=paper: the paper's constant 1e-4 and its last weights; tiny's 14 steps: no average."""
    optim = lambda cfg: (cfg.optim.lr, cfg.optim.schedule, cfg.optim.warmup_steps, cfg.ema_decay)  # noqa: E731
    assert optim(_compose(tmp_path, "experiment=walt", "scale=default").tokenizer) == (1e-3, "cosine", 200, 0.99)
    assert optim(_compose(tmp_path, "experiment=walt", "scale=paper").tokenizer) == (1e-4, "constant", 0, None)
    assert optim(_compose(tmp_path, "experiment=ae").tokenizer) == (1e-3, "cosine", 200, None)


@pytest.mark.parametrize(("decay", "ok"), [(0.999, True), (None, True), (1.0, False), (0.0, False)])
def test_the_ema_decay_is_a_fraction(tmp_path, decay, ok):
    from walt.stages.preflight import ConfigError, check

    cfg = _compose(tmp_path, "experiment=ae", f"tokenizer.ema_decay={'null' if decay is None else decay}")
    if ok:
        check(cfg)
    else:
        with pytest.raises(ConfigError, match=r"tokenizer.ema_decay=.*in \(0, 1\)"):
            check(cfg)


@pytest.mark.slow
def test_the_ema_is_exported_and_validated(tiny_root):
    """With ``tokenizer.ema_decay`` the exported tokenizer is the checkpoint's average (not the last step's
    weights), its normalisation is the train split's exactly, and the stored val ADE is that tokenizer's."""
    walt_train(tiny_root, "experiment=ae", "tokenizer.ema_decay=0.9", "seed=3")
    cfg = _compose(tiny_root, "experiment=ae", "tokenizer.ema_decay=0.9", "seed=3")
    from walt.stages.tokenizer import tokenizer_entry

    entry = tokenizer_entry(cfg.paths.store, cfg)
    ckpt = torch.load(entry.checkpoint, map_location="cpu", weights_only=False)
    average, current = ckpt["state_dict"], ckpt["current_model_state"]
    tok = load_tokenizer(entry.export)
    exported = tok.state_dict()
    assert torch.equal(exported["embed.weight"], average["tokenizer.embed.weight"])
    assert not torch.equal(exported["embed.weight"], current["tokenizer.embed.weight"])
    dm = instantiate(cfg.data, token_store=None, token_store_hash=None, progress=False)
    dm.setup()
    train = torch.from_numpy(dm.dataset("train").index.arrays["trajectory"])
    assert torch.equal(tok.mean, train.mean(0)) and torch.equal(tok.std, train.std(0).clamp_min(1e-3))
    val = torch.from_numpy(dm.dataset("val").index.arrays["trajectory"])
    with torch.no_grad():
        ade = trajectory_errors(tok(val)["recon_n"] * tok.std + tok.mean, val)["ade"]
    stored = json.loads((entry.path / "metrics.json").read_text())["metrics"]["val/ade"]
    assert float(ade) == pytest.approx(stored, rel=1e-5)
