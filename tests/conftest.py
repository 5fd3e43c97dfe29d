"""Shared fixtures: one tiny NAVSIM-format data root per test session."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

import helpers
from helpers import walt_train, write_toy_logs

os.environ.setdefault("MPLBACKEND", "Agg")

if os.environ.get("PYTEST_XDIST_WORKER"):
    # `make test` runs one worker per core: a worker's own torch work (the in-process trainings) runs one
    # thread, so it does not wait on threads the other worker's commands hold (with two, a planner-overfit
    # test took 16-71 s instead of 6; the whole suite 1020 s instead of 810, one run each on 2 cores).
    # The commands a test starts keep torch's default: they run while their worker waits. So does one run in
    # this process (helpers.run_cli), whose results must equal those of a command run in a process of its own.
    import torch

    helpers.COMMAND_THREADS = torch.get_num_threads()
    torch.set_num_threads(1)

TRAIN_LOGS = [f"train_{i:02d}" for i in range(6)]
VAL_LOGS = [f"val_{i:02d}" for i in range(2)]
TEST_LOGS = [f"test_{i:02d}" for i in range(3)]
N_FRAMES = 40  # 27 scenes per log with frame_interval = 1


@pytest.fixture(scope="session")
def openscene_root(tmp_path_factory) -> Path:
    """``<root>/navsim_logs/{trainval,test}/*.pkl`` of kinematic toy drives."""
    root = tmp_path_factory.mktemp("openscene")
    logs = root / "navsim_logs"
    write_toy_logs(logs, "trainval", TRAIN_LOGS + VAL_LOGS, N_FRAMES, seed=0)
    write_toy_logs(logs, "test", TEST_LOGS, N_FRAMES, seed=100)
    return root


@pytest.fixture(scope="session")
def split_specs(openscene_root) -> dict:
    logs = openscene_root / "navsim_logs"
    return {
        "train": {"logs_dir": str(logs / "trainval"), "logs": TRAIN_LOGS},
        "val": {"logs_dir": str(logs / "trainval"), "logs": VAL_LOGS},
        "test": {"logs_dir": str(logs / "test")},
    }


@pytest.fixture(scope="session")
def tiny_root(tmp_path_factory) -> Path:
    """The folder whose ``walt-outputs/`` holds the tiny embedded world and stage store that every
    command-line test shares (``walt_train(tiny_root, ...)``): the world, world model and tokens are
    built once, and each test adds the stages it needs."""
    return tmp_path_factory.mktemp("tiny")


@pytest.fixture(scope="session")
def pipeline(tiny_root):
    """``walt-train stage=all scale=tiny`` without an experiment: the world, the data summary, the
    world model and its token store in ``tiny_root``; (root, that run's stages.json)."""
    walt_train(tiny_root)
    runs = sorted((tiny_root / "walt-outputs" / "logs" / "all" / "runs").iterdir())
    return tiny_root, json.loads((runs[-1] / "stages.json").read_text())


@pytest.fixture(scope="session")
def chain(pipeline):
    """``chain(experiment)``: the run folder (``results.json``, ``stages.json``) of ``walt-train
    experiment=<experiment> scale=tiny`` in ``tiny_root``, run once per session: the tests that read a
    finished chain share one command instead of each starting one that reuses every entry."""
    root, _ = pipeline
    runs: dict[str, Path] = {}

    def run(experiment: str) -> Path:
        if experiment not in runs:
            run_dir = root / "walt-outputs" / "logs" / "chains" / experiment
            walt_train(root, f"experiment={experiment}", "eval.progress=false", f"hydra.run.dir={run_dir}")
            runs[experiment] = run_dir
        return runs[experiment]

    return run
