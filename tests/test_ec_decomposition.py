"""The EC decomposition (walt.analysis.ec_decomposition): log-keyed starting noise, the three noise
modes of one planner, the seed spread, and a decomposition scored on the tiny world's test split."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from walt._conf import config_dir
from walt.analysis import ec_decomposition as ecd
from walt.eval.split import metric_cache_paths
from walt.models.flow import RectifiedFlow
from walt.stages.data import only_splits
from walt.stages.reference import load_references, split_metric_cache
from walt.tasks.planner import plan_split as stage_plan_split

SHAPE = (2, 32)


def test_the_diagnostic_draws_the_plan_stages_noise_for_every_mode():
    from types import SimpleNamespace

    flow = RectifiedFlow()
    task = SimpleNamespace(flow=flow, target=SimpleNamespace(shape=SHAPE), device="cpu")
    batch = {"scene_idx": torch.arange(6), "log_idx": torch.tensor([0, 0, 0, 1, 1, 7])}
    for mode in ecd.MODES:  # what plan.noise=<mode> plans from
        index = batch["log_idx"] if mode == "log" else batch["scene_idx"]
        assert torch.equal(ecd.start_noise(task, batch, mode, 3), flow.plan_noise(3, index, SHAPE, mode))
    z = ecd.start_noise(task, batch, "log", 0)
    assert torch.equal(z[0], z[2]) and torch.equal(z[3], z[4]) and not torch.allclose(z[0], z[3])
    assert not torch.allclose(z, ecd.start_noise(task, batch, "log", 1))  # another sample seed, other noise
    assert abs(float(ecd.start_noise(task, {"scene_idx": torch.arange(400)}, "scene", 3).std()) - 1.0) < 0.05
    assert not ecd.start_noise(task, batch, "zero", 0).any()
    with pytest.raises(ValueError, match="unknown noise mode"):
        ecd.start_noise(task, batch, "clip", 0)


def test_seed_spread_by_hand():
    plans = np.zeros((2, 3, 8, 3))
    plans[1, :, :, 0] = 2.0  # seed 1 is 2 m further along x everywhere: std sqrt(2) (ddof 1)
    plans[1, 0, -1, 1] = 2.0  # and scene 0's final waypoint 2 m to the side too: sqrt(2 + 2)
    out = ecd.seed_spread(plans)
    assert out["final"] == pytest.approx((2 * math.sqrt(2) + 2.0) / 3)
    assert out["waypoints"] == pytest.approx((23 * math.sqrt(2) + 2.0) / 24)
    with pytest.raises(ValueError, match="seeds"):
        ecd.seed_spread(plans[:1])


@pytest.fixture(scope="module")
def one_thread():
    """Tiny networks plan faster on one thread, and do not slow down when other work shares the cores."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def tiny(pipeline, one_thread):
    """An untrained raw-waypoint planner on the tiny world's tokens, its test split and scoring inputs."""
    from walt.stages.planner import build_planner

    root, _ = pipeline
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose("train", overrides=[f"paths.root={Path(root) / 'walt-outputs'}", "scale=tiny", "experiment=raw"])
    dm = instantiate(cfg.data, splits=only_splits(cfg, "test"), progress=False)
    dm.setup()
    torch.manual_seed(0)
    task = build_planner(cfg, dm.token_source.token_shape[-1], dm.token_source.grid, None)
    paths = metric_cache_paths(split_metric_cache(cfg))
    return task, dm.dataset("test"), paths, load_references(cfg)


def test_the_noise_modes_of_one_planner(tiny):
    task, ds, _, _ = tiny
    batch = ds.__getitems__(list(range(len(ds))))
    logs = batch["log_idx"]
    assert len(set(logs.tolist())) > 1
    shape = task.target.shape
    scene = ecd.start_noise(task, batch, "scene", 3)
    assert torch.equal(scene, task.flow.plan_noise(3, batch["scene_idx"], shape))
    log = ecd.start_noise(task, batch, "log", 3)
    for i in range(len(ds)):
        same = logs == logs[i]
        assert torch.equal(log[same], log[i].expand(int(same.sum()), *shape))
    assert len(torch.unique(log.reshape(len(ds), -1), dim=0)) == len(set(logs.tolist()))  # one noise per log
    assert len(torch.unique(scene.reshape(len(ds), -1), dim=0)) == len(ds)  # one noise per scene
    assert torch.count_nonzero(ecd.start_noise(task, batch, "zero", 3)) == 0
    with pytest.raises(ValueError, match="noise mode"):
        ecd.start_noise(task, batch, "nope", 0)
    # fresh noise is the plan stage's own planning, scene by scene
    fresh = ecd.plan_split(task, ds, "scene", task.sample_seed, batch_size=7)
    stage = stage_plan_split(task, ds, batch_size=64, progress=False)
    assert fresh.keys() == stage.keys()
    for t in stage:
        np.testing.assert_allclose(fresh[t], stage[t], atol=1e-6)
    zero_a = ecd.plan_split(task, ds, "zero", 0)
    zero_b = ecd.plan_split(task, ds, "zero", 5)
    assert all(np.array_equal(zero_a[t], zero_b[t]) for t in zero_a)  # z0 = 0 knows no seed
    other = ecd.plan_split(task, ds, "scene", task.sample_seed + 1)
    assert not all(np.array_equal(other[t], stage[t]) for t in stage)


def test_a_decomposition_on_the_tiny_split(tiny):
    task, ds, paths, refs = tiny
    out = ecd.decompose(task, ds, paths, refs, seeds=range(2), score_seeds=1)
    assert list(out) == list(ecd.MODES)
    for mode in ("scene", "log"):
        r = out[mode]
        assert r["seeds"] == [0] and len(r["scores"]) == 1 and len(r["open_loop"]) == 1
        assert r["scores"][0]["scenes"] == len(paths) and r["scores"][0]["v2_ec_scenes"] > 0
        assert 0.0 <= r["scores"][0]["v2_ec"] <= 1.0 and r["spread"]["waypoints"] > 0.0
    assert out["zero"]["seeds"] == [0] and out["zero"]["spread"] is None
    # the fresh-noise seed 0 scores as the eval stage's scorer scores those plans
    from walt.analysis.ceiling import score_plans

    _, summary = score_plans(paths, ecd.plan_split(task, ds, "scene", 0), refs)
    assert out["scene"]["scores"][0] == summary
