"""bf16 autocast (Lightning's ``precision="bf16-mixed"`` on CPU) gives finite losses that agree with fp32
on a tiny batch, for the world model, every Stage 1 objective and the planner; the precision is part of
each training stage's key, so an fp32 and a bf16 run never share a trained entry."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from walt._conf import config_dir

# bf16 keeps 8 bits of mantissa (~0.4% per rounding); over a few layers the losses stay within 3%
TOLERANCE = 0.03


def _cfg(tmp_path: Path, *overrides: str):
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        return compose("train", overrides=[f"paths.root={tmp_path}", "scale=tiny", *overrides])


def _batch(n: int = 16, tokens: int = 64, channels: int = 32) -> dict:
    g = torch.Generator().manual_seed(0)
    future = torch.cumsum(torch.rand(n, 10, 3, generator=g) * torch.tensor([4.0, 0.2, 0.02]), 1)
    return {
        "trajectory": future[:, :8],
        "history": -future[:, :4].flip(1),
        "future": future,
        "wm_tokens": torch.randn(n, tokens, channels, generator=g),
        "ego_status": torch.randn(n, 8, generator=g),
        "scene_idx": torch.arange(n),
        "log_idx": torch.arange(n) // 2,
    }


@torch.no_grad()
def _both(loss_fn) -> tuple[float, float]:
    fp32 = float(loss_fn())
    with torch.autocast("cpu", dtype=torch.bfloat16):
        bf16 = float(loss_fn())
    return fp32, bf16


def _agree(fp32: float, bf16: float) -> None:
    assert torch.isfinite(torch.tensor(bf16)), bf16
    assert abs(bf16 - fp32) <= TOLERANCE * abs(fp32), (fp32, bf16)


@pytest.mark.parametrize("experiment", ["ae", "walt", "jepa"])
def test_stage_1_losses_in_bf16_agree_with_fp32(tmp_path, experiment):
    from walt.stages.tokenizer import build_task

    torch.manual_seed(0)
    task = build_task(_cfg(tmp_path, f"experiment={experiment}"), (64, 32))
    batch = _batch()
    task.tokenizer.set_normalization(batch["trajectory"])
    _agree(*_both(lambda: task.objective(task.tokenizer, batch, 0, 0)[0].total))


@pytest.mark.parametrize("experiment", ["raw", "walt", "repa"])
def test_stage_2_losses_in_bf16_agree_with_fp32(tmp_path, experiment):
    from walt.stages.planner import build_planner
    from walt.utils.config import arguments

    cfg = _cfg(tmp_path, f"experiment={experiment}")
    torch.manual_seed(0)
    tok = arguments(cfg.tokenizer.model) if experiment != "raw" else None
    task = build_planner(cfg, 32, (8, 8), tok)
    batch = _batch()
    task.target.fit(batch["trajectory"])
    _agree(*_both(lambda: task.objective(task.net, task.target, batch, 0).total))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert torch.isfinite(task.plan(batch)).all()


def test_world_model_loss_in_bf16_agrees_with_fp32(tmp_path):
    from walt.stages.world_model import model_config
    from walt.tasks.world_model import WorldModelPretraining

    cfg = _cfg(tmp_path)
    torch.manual_seed(0)
    task = WorldModelPretraining(model=model_config(cfg), pos_weight=5.0, optim={})
    m = task.net.cfg
    g = torch.Generator().manual_seed(0)
    batch = {
        "bev": (torch.rand(4, m.in_channels, m.raster, m.raster, generator=g) < 0.1).float(),
        "future": (torch.rand(4, m.out_channels, m.raster, m.raster, generator=g) < 0.05).float(),
    }
    _agree(*_both(lambda: task._loss(batch)[0]))


def test_the_precision_keys_every_training_stage(tmp_path):
    from walt.stages.planner import planner_entry
    from walt.stages.tokenizer import tokenizer_entry
    from walt.stages.world_model import world_model_entry

    for make in (tokenizer_entry, planner_entry, world_model_entry):
        fp32 = make(str(tmp_path), _cfg(tmp_path, "experiment=walt", "trainer.precision=32-true"))
        bf16 = make(str(tmp_path), _cfg(tmp_path, "experiment=walt", "trainer.precision=bf16-mixed"))
        assert fp32.hash != bf16.hash and fp32.config["trainer"] == {"precision": "32-true"}


def test_compiling_keeps_the_networks_checkpoint_keys_and_the_stage_key(tmp_path):
    """``<stage>.compile`` compiles each task's network in place (compilation itself happens on the
    first step, which ``experiments/benchmarks/training_precision.py --compile`` times): the state-dict
    keys stay the eager ones, so its checkpoints load into an eager task, and the stage key is the same."""
    from walt.stages.planner import build_planner, planner_entry
    from walt.stages.tokenizer import build_task
    from walt.utils.config import arguments

    cfg = _cfg(tmp_path, "experiment=walt")
    for task, network in (
        (build_planner(cfg, 32, (8, 8), arguments(cfg.tokenizer.model)), "net"),
        (build_task(cfg, (64, 32)), "tokenizer"),
    ):
        assert task.networks == (network,)
        keys = list(task.state_dict())
        assert getattr(task, network)._compiled_call_impl is None
        task.compile_networks()
        assert getattr(task, network)._compiled_call_impl is not None and list(task.state_dict()) == keys
    on = planner_entry(str(tmp_path), _cfg(tmp_path, "experiment=walt", "planner.compile=true"))
    assert on.hash == planner_entry(str(tmp_path), cfg).hash
