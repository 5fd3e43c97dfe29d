"""Stage 2 from the command line: latent (walt), REPA-Traj (repa) and the blind control under 2-rank DDP."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from walt._conf import config_dir
from walt.models.tokenizer import load_tokenizer
from walt.tasks.base import load_task
from walt.tasks.callbacks import PlanWriter

from helpers import copy_upstream, walt_train

VARIANTS = {  # experiment -> (the loss terms its objective returns, extra overrides)
    "walt": ({"flow"}, []),
    "repa": ({"flow", "repa"}, []),
    "blind": ({"flow"}, ["trainer=ddp_cpu"]),
}


def _compose(root: Path, experiment: str):
    overrides = [f"paths.root={root / 'walt-outputs'}", f"experiment={experiment}", "scale=tiny"]
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        return compose("train", overrides=overrides)


def _entries(root: Path, experiment: str) -> tuple[Path, Path | None]:
    """This experiment's planner entry and the tokenizer entry it uses (by config, as the stage finds them)."""
    from walt.stages.planner import planner_entry, planner_tokenizer

    cfg = _compose(root, experiment)
    tok = planner_tokenizer(cfg)
    return planner_entry(cfg.paths.store, cfg).path, (tok.path if tok is not None else None)


def _datamodule(root: Path, experiment: str):
    cfg = _compose(root, experiment)
    dm = instantiate(cfg.data, progress=False, batch_size=16)
    dm.setup()
    return dm


@pytest.mark.slow
@pytest.mark.parametrize("experiment", list(VARIANTS))
def test_stage_2_from_the_command_line(experiment, pipeline, chain, tmp_path):
    shared, _ = pipeline
    root = shared
    terms, extra = VARIANTS[experiment]
    if extra:  # DDP: a store of its own, or the run would reuse the planner another test trained (not keyed)
        root = tmp_path / "ddp"
        copy_upstream(shared, root / "walt-outputs" / "store")
        out = walt_train(root, f"experiment={experiment}", "stage=planner", *extra, process=True)
        assert "MEMBER: 2/2" in out.stdout + out.stderr  # Lightning's line of the second rank's process group
    else:
        chain(experiment)
    entry, tok_entry = _entries(root, experiment)
    metrics = json.loads((entry / "metrics.json").read_text())
    assert metrics["target"] == ("latent" if experiment == "walt" else "raw")
    assert metrics["sampling_steps"] == 10 and metrics["epochs"] == 2
    val = metrics["val"]
    assert val["l2_4s"] == pytest.approx(val["fde"]) and all(0 < val[k] < 100 for k in ("ade", "l2_1s", "l2_2s"))
    plans = pickle.loads((entry / "predictions" / "val.pkl").read_bytes())
    assert len(plans) == metrics["val_scenes"]
    assert all(p.shape == (8, 3) and p.dtype == np.float32 and np.isfinite(p).all() for p in plans.values())

    # the checkpoint loads back with its objective and reproduces the stored plans
    task = load_task(entry / "checkpoints" / "last.ckpt", map_location="cpu").eval()
    batch = _datamodule(root, experiment).dataset("val").__getitems__([0, 1])
    assert set(task.objective(task.net, task.target, batch, 0).losses) == terms
    for tok in task.frozen_tokenizers():  # the Stage 1 tokenizer travels in the checkpoint, unchanged
        ref = load_tokenizer(tok_entry / "tokenizer.pt").state_dict()
        assert all(torch.equal(v, ref[k]) for k, v in tok.state_dict().items())
    # trainer.predict with PlanWriter gives the same {token: poses} (blind: the same derangement of the tokens)
    out = tmp_path / "val.pkl"
    trainer = L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False, callbacks=[PlanWriter(out)])
    trainer.predict(task, dataloaders=_datamodule(root, experiment).val_dataloader(), return_predictions=False)
    again = pickle.loads(out.read_bytes())
    assert again.keys() == plans.keys()
    assert all(np.allclose(again[t], plans[t], atol=1e-5) for t in plans)
