"""The reference and eval stages on the tiny embedded world, walt-eval, and the planner's test step."""

from __future__ import annotations

import csv
import json
import math
import os
import pickle
import shutil
from pathlib import Path

import lightning as L
import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from walt._conf import config_dir
from walt.eval.split import BatchScorer, metric_cache_paths
from walt.stages.reference import load_references, split_metric_cache
from walt.tasks.base import load_task

from helpers import run_cli


def _cfg(root: Path, *overrides: str):
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        return compose("train", overrides=[f"paths.root={root / 'walt-outputs'}", "scale=tiny", *overrides])


def _summaries(root: Path) -> dict[str, Path]:
    out = {}
    for entry in (root / "walt-outputs" / "store" / "eval").iterdir():
        if entry.is_dir() and not entry.name.endswith(".partial"):
            out.setdefault(json.loads((entry / "summary.json").read_text())["agent"], []).append(entry)
    return out


def _raw_entry(root: Path) -> Path:
    """The eval entry of ``experiment=raw``'s test plans (a sweep in the shared store adds other seeds' ones)."""
    from walt.stages.plan import plan_entry

    plans = plan_entry(_cfg(root, "experiment=raw"), "test").hash
    (entry,) = [e for e in _summaries(root)["raw"] if _summary(e)["stage_hashes"]["plan"] == plans]
    return entry


def _summary(entry: Path) -> dict:
    return json.loads((entry / "summary.json").read_text())


@pytest.fixture(scope="module")
def raw_run(tiny_root, chain) -> Path:
    chain("raw")
    return tiny_root


@pytest.mark.slow
def test_the_chain_scores_the_planner_and_the_baselines(raw_run):
    entries = _summaries(raw_run)
    assert {"raw", "human", "constant_velocity"} <= set(entries)
    cfg = _cfg(raw_run, "experiment=raw")
    n_scenes = len(metric_cache_paths(split_metric_cache(cfg)))
    for name in ("raw", "human", "constant_velocity"):
        (entry,) = [_raw_entry(raw_run)] if name == "raw" else entries[name]
        summary = json.loads((entry / "summary.json").read_text())
        assert summary["scenes"] == n_scenes and summary["semantics"]["v1"] == "navsim v1.1 PDMS"
        assert summary["token_list_hash"] and summary["stage_hashes"]["reference"]
        with open(entry / "scenes.csv") as f:
            rows = list(csv.DictReader(f))
        assert len(rows) == n_scenes and {"v1_pdms", "v2_epdms", "v2_ec", "v2_tlc"} <= set(rows[0])
        pdms = [float(r["v1_pdms"]) for r in rows]
        assert summary["v1_pdms"] == pytest.approx(np.mean(pdms))
        # EC is defined wherever a scene has a predecessor 0.5 s earlier in its log
        assert summary["v2_ec_scenes"] > 0 and sum(r["v2_ec"] != "" for r in rows) == summary["v2_ec_scenes"]
    human = json.loads((entries["human"][0] / "summary.json").read_text())
    # the logged expert, unfiltered (v1): no at-fault collision, right direction, and (v2) no red light
    assert human["v1_nc"] >= 0.99 and human["v1_ddc"] >= 0.99 and human["v2_tlc"] >= 0.99
    assert human["v1_pdms"] > json.loads((entries["constant_velocity"][0] / "summary.json").read_text())["v1_pdms"]
    table = sorted((raw_run / "walt-outputs").glob("logs/**/eval/table.md"))
    assert table and "| human |" in table[-1].read_text()


@pytest.mark.slow
def test_walt_eval_scores_a_predictions_file_like_the_stage(raw_run, tmp_path):
    from walt.eval.predictions import load_predictions
    from walt.stages.plan import PLANS, plan_entry

    stage = _summary(_raw_entry(raw_run))  # the score names the plans it scored
    planned = plan_entry(_cfg(raw_run, "experiment=raw"), "test")
    npz = planned.file(PLANS)
    plans = load_predictions(npz)
    path = tmp_path / "mine.pkl"
    path.write_bytes(pickle.dumps(plans))
    shutil.copyfile(npz, tmp_path / "theirs.npz")
    for name, file in (("mine", path), ("theirs", tmp_path / "theirs.npz")):  # a pickle and a plans .npz
        cmd = [f"predictions={file}", "version=v1", "scale=tiny", "eval.baselines=[]", "eval.progress=false"]
        out = run_cli(raw_run, "walt-eval", *cmd)
        assert out.returncode == 0, out.stderr[-3000:]
        (mine,) = _summaries(raw_run)[name]
        summary = json.loads((mine / "summary.json").read_text())
        assert "v2_epdms" not in summary and summary["v1_pdms"] == pytest.approx(stage["v1_pdms"])
    # a bad plan is refused with the file and the scene token
    token = next(iter(plans))
    plans[token] = np.zeros((7, 3), dtype=np.float32)
    path.write_bytes(pickle.dumps(plans))
    cmd[0] = f"predictions={path}"
    out = run_cli(raw_run, "walt-eval", *cmd)  # refused before scoring
    assert out.returncode != 0 and "mine.pkl" in out.stderr and token in out.stderr and "(8, 3)" in out.stderr


@pytest.mark.slow
def test_the_planners_test_step_reports_the_stages_scores(raw_run):
    from walt.stages.planner import planner_entry

    cfg = _cfg(raw_run, "experiment=raw")
    task = load_task(planner_entry(cfg.paths.store, cfg).checkpoint, map_location="cpu")
    task.attach_scorer(BatchScorer(metric_cache_paths(split_metric_cache(cfg)), load_references(cfg)))
    dm = instantiate(cfg.data, progress=False, batch_size=8)
    dm.setup()
    trainer = L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False)
    (result,) = trainer.test(task, dataloaders=dm.test_dataloader(), verbose=False)
    stage = _summary(_raw_entry(raw_run))
    for key in ("v1_pdms", "v2_epdms", "v1_nc", "v2_ec"):
        assert result[f"test/{key}"] == pytest.approx(stage[key], abs=1e-5), key
    assert result["test/scenes"] == stage["scenes"] and not math.isnan(result["test/v2_ec"])


def _default_human_summary() -> dict | None:
    """The human's eval summary on the default world's test split, where a run has made one."""
    root = Path(os.environ.get("WALT_HOME", Path.cwd() / "walt-outputs"))
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose("train", overrides=[f"paths.root={root}", "scale=default"])
    store = root / "store" / "eval"
    for summary in sorted(store.glob("*/summary.json")) if store.is_dir() else []:
        s = json.loads(summary.read_text())
        if s.get("agent") == "human" and s["stage_hashes"].get("world") == _world_hash(cfg):
            return s
    return None


def _world_hash(cfg) -> str:
    from walt.stages.world import world_entry

    return world_entry(cfg.paths.store, cfg.world).hash


@pytest.mark.parametrize("metric", ["v1_nc", "v1_ddc", "v2_tlc", "v1_dac"])
def test_the_human_is_a_good_expert_on_the_default_test_split(metric):
    """Asserted where a default run has scored the human (``$WALT_HOME``, else ./walt-outputs)."""
    summary = _default_human_summary()
    if summary is None:
        pytest.skip("no default-scale run here: walt-train experiment=raw (or walt-eval) scores the human")
    assert summary[metric] >= 0.99
