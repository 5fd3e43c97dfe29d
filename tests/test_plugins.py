"""What README's "Adding ..." sections promise, each done here without editing a file under ``src/``: a new
Stage 1 loss term (a class and one YAML), a new network (a ``_target_`` with its config class), a new
experiment (one YAML) and a new stage (a registered function)."""

from __future__ import annotations

import json
import os
import subprocess
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from hydra import compose, initialize_config_dir
from torch import nn

from walt._conf import config_dir
from walt.models.terms import LossTerm, TermResult
from walt.models.tokenizer import TokenizerConfig, TrajectoryTokenizer

from helpers import walt_exe

TESTS = Path(__file__).resolve().parent


# ------------------------------------------------------------------------------- a new loss term


@dataclass(frozen=True)
class CosineConfig:
    weight: float = 1.0

    def __post_init__(self) -> None:
        if self.weight < 0:
            raise ValueError(f"weight={self.weight}: must be >= 0")


class CosineToTeacherTerm(LossTerm):
    """1 - cos between the projected mean of z_sem and the mean of the scene's world-model tokens."""

    config_class = CosineConfig
    needs = ("wm_tokens",)

    def __init__(self, context, **settings):
        super().__init__()
        self.cfg = CosineConfig(**settings)
        self.project = nn.Linear(context.tokenizer.sem_channels, context.teacher_shape[1])

    def forward(self, tokenizer, batch, out, epoch, step) -> TermResult:
        cos = F.cosine_similarity(self.project(out["z_sem"]).mean(1), batch["wm_tokens"].float().mean(1), dim=-1)
        return TermResult({"cosine": (1 - cos).mean()}, {"cosine": self.cfg.weight})


COSINE_YAML = """\
# @package tokenizer
objective: cosine
task: walt.tasks.TokenizerPretraining
terms:
  cosine:
    _target_: test_plugins.CosineToTeacherTerm
    weight: 0.5
"""

# ------------------------------------------------------------------------------- a new network


@dataclass(frozen=True)
class WideConfig(TokenizerConfig):
    widen: int = 2

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.widen not in (1, 2, 4):
            raise ValueError(f"widen={self.widen}: expected 1, 2 or 4")


class WideTokenizer(TrajectoryTokenizer):
    """The tokenizer with a hidden width ``widen`` times its config's."""

    config_class = WideConfig

    def __init__(self, **fields):
        cfg = WideConfig(**fields)
        base = {k: v for k, v in vars(cfg).items() if k != "widen"}
        super().__init__(TokenizerConfig(**(base | {"hidden": cfg.hidden * cfg.widen})))
        self.cfg = cfg
        self.widen = cfg.widen

    def config_dict(self) -> dict:
        return dict(vars(self.cfg))


def _env() -> dict:
    return os.environ | {"PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}


def _train(root: Path, *args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    quiet = ["world.progress=false", "world_model.progress=false", "data.progress=false"]
    cmd = [walt_exe("walt-train"), *args, "scale=tiny", *quiet, "trainer.enable_progress_bar=false"]
    return subprocess.run(cmd, cwd=root, capture_output=True, text=True, timeout=timeout, env=_env())


@pytest.mark.slow
def test_a_new_loss_term_trains_into_its_own_entry(tiny_root, tmp_path):
    conf = tmp_path / "conf"
    (conf / "tokenizer" / "objective").mkdir(parents=True)
    (conf / "tokenizer" / "objective" / "cosine.yaml").write_text(COSINE_YAML)
    search = f"hydra.searchpath=[file://{conf}]"
    out = _train(tiny_root, "experiment=walt", "tokenizer/objective=cosine", "stage=all", search, "planner.target=null")
    assert out.returncode == 0, out.stderr[-3000:]
    store = tiny_root / "walt-outputs" / "store" / "tokenizer"

    def cosine_entries() -> list[Path]:  # the objective's, not any tokenizer's cosine schedule
        return [
            p
            for p in store.glob("*/stage.json")
            if json.loads(p.read_text())["config"]["tokenizer"]["objective"] == "cosine"
        ]

    (entry,) = cosine_entries()
    manifest = json.loads(entry.read_text())
    assert manifest["config"]["tokenizer"]["terms"]["cosine"]["weight"] == 0.5
    assert set(manifest["inputs"]) == {"tokens"}  # the term needs wm_tokens: the stage loaded and keyed them
    metrics = json.loads((entry.parent / "metrics.json").read_text())["metrics"]
    assert 0 <= metrics["train/cosine"] <= 2 and metrics["val/ade"] > 0
    # another weight is another entry
    again = _train(
        tiny_root,
        "experiment=walt",
        "tokenizer/objective=cosine",
        "stage=tokenizer",
        search,
        "tokenizer.terms.cosine.weight=0.25",
    )
    assert again.returncode == 0, again.stderr[-3000:]
    assert len(cosine_entries()) == 2


def _compose(tmp_path, *overrides):
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        return compose("train", overrides=[f"paths.root={tmp_path}", "scale=tiny", *overrides])


def test_a_new_network_is_a_target_checked_by_its_config_class(tmp_path):
    from walt.stages.preflight import ConfigError, check
    from walt.stages.tokenizer import build_task

    target = "tokenizer.model._target_=test_plugins.WideTokenizer"
    cfg = _compose(tmp_path, "experiment=ae", target, "+tokenizer.model.widen=4")
    check(cfg)
    task = build_task(cfg)
    assert isinstance(task.tokenizer, WideTokenizer) and task.tokenizer.encoder.layers[0].linear1.in_features == 128
    with pytest.raises(ConfigError, match=r"tokenizer.model.*widen=3: expected 1, 2 or 4"):
        check(_compose(tmp_path, "experiment=ae", target, "+tokenizer.model.widen=3"))
    with pytest.raises(ConfigError, match=r"tokenizer.model.widen"):  # the shipped network has no such field
        check(_compose(tmp_path, "experiment=ae", "+tokenizer.model.widen=2"))
    # its spec travels with the exported tokenizer, so Stage 2 rebuilds this class
    from walt.models.tokenizer import build_tokenizer, tokenizer_spec

    rebuilt = build_tokenizer(tokenizer_spec(task.tokenizer))
    assert type(rebuilt) is WideTokenizer and rebuilt.widen == 4
    x = torch.zeros(2, 8, 3)
    assert rebuilt(x)["recon_n"].shape == (2, 8, 3)


def test_a_new_experiment_is_one_yaml(tmp_path):
    conf = tmp_path / "conf" / "experiment"
    conf.mkdir(parents=True)
    (conf / "walt_strong.yaml").write_text(
        textwrap.dedent(
            """\
            # @package _global_
            defaults:
              - override /tokenizer/objective: walt
            experiment_name: walt_strong
            tokenizer:
              terms: {align: {lambda_align: 0.5}}
            planner: {target: latent}
            """
        )
    )
    from walt.stages.preflight import check
    from walt.stages.tokenizer import tokenizer_entry

    cfg = _compose(tmp_path, f"hydra.searchpath=[file://{tmp_path / 'conf'}]", "experiment=walt_strong")
    check(cfg)
    assert cfg.tokenizer.terms.align.lambda_align == 0.5 and cfg.tokenizer.task == "walt.tasks.TokenizerPretraining"
    walt = _compose(tmp_path, "experiment=walt")
    assert tokenizer_entry(str(tmp_path), cfg).hash != tokenizer_entry(str(tmp_path), walt).hash
    strong = _compose(
        tmp_path, "experiment=walt", "tokenizer.terms.align.lambda_align=0.5", "experiment_name=walt_strong"
    )
    assert tokenizer_entry(str(tmp_path), cfg).hash == tokenizer_entry(str(tmp_path), strong).hash


def test_a_new_stage_is_a_registered_function(tmp_path):
    from walt.stages import STAGES, StageContext, StageStore, register_stage, stage_plan
    from walt.stages.keys import Reads, keyed

    reads = Reads(("seed", "tokens"))

    @register_stage("probe_test", help="a stage of the test's own", after=("tokens",), reads=lambda cfg: reads)
    def run_probe(cfg, ctx: StageContext) -> dict:
        entry = ctx.store.entry("probe_test", keyed(cfg, reads))

        def make(work: Path) -> None:
            (work / "seed.txt").write_text(str(cfg.seed))

        entry.ensure(make)
        return {"path": str(entry.path), "hash": entry.hash}

    try:
        cfg = _compose(tmp_path, "stage=probe_test", "seed=5")
        assert [s.name for s in stage_plan(cfg)] == ["probe_test"]
        result = run_probe(cfg, StageContext(StageStore(tmp_path / "store"), tmp_path))
        assert (Path(result["path"]) / "seed.txt").read_text() == "5"
        again = run_probe(
            _compose(tmp_path, "stage=probe_test", "seed=5", "tokens.rebuild=true"),
            StageContext(StageStore(tmp_path / "store"), tmp_path),
        )
        assert again["hash"] == result["hash"]  # tokens.rebuild is NOT_KEYED
    finally:
        del STAGES["probe_test"]
