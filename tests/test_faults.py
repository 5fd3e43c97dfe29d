"""Faults the project runs on itself, at the tiny scale: a job killed in the middle of each training
stage, a damaged checkpoint, a killed world generation, two identical commands at once. Each must end
with the result of an uninterrupted run (or a named error), never a hang: every command runs under a
timeout."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from walt._conf import config_dir

from helpers import copy_upstream, run_cli, walt_exe

TESTS = Path(__file__).resolve().parent
TIMEOUT = 300
QUIET = [
    "scale=tiny",
    "world.progress=false",
    "world_model.progress=false",
    "data.progress=false",
    "eval.progress=false",
    "plan.progress=false",
    "trainer.enable_progress_bar=false",
]


def _run(root: Path, *args: str, app: str = "walt-train") -> subprocess.CompletedProcess:
    env = os.environ | {"PYTHONPATH": os.pathsep.join(filter(None, [str(TESTS), os.environ.get("PYTHONPATH")]))}
    cmd = [walt_exe(app), *args, *QUIET]
    return subprocess.run(cmd, cwd=root, capture_output=True, text=True, timeout=TIMEOUT, env=env)


def _kill_in(task: str, batch: int = 0) -> str:
    return f"+callbacks.kill={{_target_:helpers.KillDuring,task:{task},epoch:1,batch:{batch}}}"


def _cfg(root: Path, *overrides: str):
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        return compose("train", overrides=[f"paths.root={root / 'walt-outputs'}", "scale=tiny", *overrides])


def _entries(root: Path) -> dict[str, Path]:
    """The world model, tokenizer and planner entries of ``experiment=walt`` in ``root``'s store."""
    from walt.stages.planner import planner_entry
    from walt.stages.tokenizer import tokenizer_entry
    from walt.stages.world_model import world_model_entry

    cfg = _cfg(root, "experiment=walt")
    store = cfg.paths.store
    return {
        "world_model": world_model_entry(store, cfg).path,
        "tokenizer": tokenizer_entry(store, cfg).path,
        "planner": planner_entry(store, cfg).path,
    }


def _weights(entry: Path, stage: str) -> dict[str, torch.Tensor]:
    file = {"world_model": "encoder.pt", "tokenizer": "tokenizer.pt", "planner": "checkpoints/last.ckpt"}[stage]
    return torch.load(entry / file, map_location="cpu", weights_only=False)["state_dict"]


@pytest.mark.slow
def test_a_job_killed_in_each_training_stage_resumes_to_the_uninterrupted_weights(tiny_root, chain, tmp_path):
    """Killed in epoch 1 of each training stage in turn, with a loader worker process (which runs ahead
    of training and draws its indices when created): the world model and the tokenizer after batch 2
    with a checkpoint after every step, so their reruns resume at batch 3; the planner right after
    epoch 0's checkpoint, so its rerun resumes at epoch 1's start. Each ends with the weights of an
    uninterrupted run without workers or step checkpoints."""
    chain("walt")  # the uninterrupted run: checkpoints after each epoch only
    reference = _entries(tiny_root)
    root = tmp_path  # a store of its own from the world's entries: the first run starts at the world model
    copy_upstream(tiny_root, root / "walt-outputs" / "store", ("world", "data", "index", "bev"))
    workers = ["data.num_workers=1", "world_model.num_workers=1"]
    kills = {
        "world_model": ("WorldModelPretraining", 2, 1),
        "tokenizer": ("TokenizerPretraining", 2, 1),
        "planner": ("LatentPlanner", 0, 0),
    }
    logs = []
    for stage, (task, batch, every) in kills.items():  # each run resumes the stage killed before, kills this one
        out = _run(root, "experiment=walt", *workers, f"checkpoint_every_n_steps={every}", _kill_in(task, batch))
        logs.append(out.stdout + out.stderr)
        assert out.returncode == -signal.SIGKILL, out.stderr[-3000:]
        entry = _entries(root)[stage]
        last = entry.with_name(entry.name + ".partial") / "checkpoints" / "last.ckpt"
        assert last.is_file() and not entry.exists(), f"{stage}: no checkpoint of its trained steps"
        state = torch.load(last, map_location="cpu", weights_only=False)["loops"]["fit_loop"]["state_dict"]
        ((position),) = state["combined_loader"]
        assert position["epoch"] == (1 if every else 0) and (position["batches"] == 3 or not every), position
        if stage == "tokenizer":  # a damaged checkpoint is named, moved aside, and the one before it used
            last.write_bytes(last.read_bytes()[:1000])
    out = run_cli(root, "walt-train", "experiment=walt", *workers, "stage=planner", *QUIET)  # the last killed stage
    assert out.returncode == 0, out.stderr[-3000:]
    logs.append(out.stdout + out.stderr)
    assert "resumes from" in logs[1] and "3 batches into epoch 1" in logs[1]  # the world model
    assert "cannot be read" in logs[2] and "last.ckpt" in logs[2] and "moved aside" in logs[2]
    assert "previous.ckpt" in logs[2] and "2 batches into epoch 1" in logs[2]  # the tokenizer: the one before
    assert "resumes from" in logs[3] and "at the end of epoch 0" in logs[3]  # the planner
    resumed = _entries(root)
    for stage in reference:
        a, b = _weights(reference[stage], stage), _weights(resumed[stage], stage)
        assert a.keys() == b.keys()
        for name in a:
            assert torch.allclose(a[name].float(), b[name].float(), atol=1e-6), f"{stage}: {name}"


def test_a_killed_world_generation_leaves_no_worker_and_resumes(tmp_path):
    """The pool's workers die with the killed command, so nothing holds the entry's lock: the rerun
    neither waits nor fails, and finishes the world."""
    more = ["world.logs={train:24,val:6,test:6}", "world.workers=2"]
    env = os.environ.copy()
    proc = subprocess.Popen(
        [walt_exe("walt-synth"), *more, *QUIET],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
    )
    world = tmp_path / "walt-outputs" / "store" / "world"
    deadline = time.monotonic() + 120
    while not any(world.glob("*.partial/navsim_logs/train/*.pkl")) and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    out = _run(tmp_path, *more, app="walt-synth")
    assert out.returncode == 0, out.stderr[-3000:]
    assert [p.name for p in world.iterdir() if p.is_dir()] and not list(world.glob("*.partial"))
    assert "is being built by" not in out.stderr  # nothing was left holding the lock


def test_two_identical_commands_at_once_share_one_build(tmp_path):
    """Both succeed; the one that waited says who it waited for and reuses the other's entry."""
    env = os.environ.copy()
    cmd = [walt_exe("walt-synth"), *QUIET]
    pipes = {"stdout": subprocess.PIPE, "stderr": subprocess.STDOUT, "text": True}
    procs = [subprocess.Popen(cmd, cwd=tmp_path, env=env, **pipes) for _ in range(2)]
    errs = [p.communicate(timeout=TIMEOUT)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errs
    assert sum("reusing it" in e for e in errs) == 1 and sum("is being built by PID" in e for e in errs) == 1
    world = tmp_path / "walt-outputs" / "store" / "world"
    assert len([p for p in world.iterdir() if p.is_dir()]) == 1


def test_non_finite_tokens_stop_training_with_a_named_error_and_nothing_is_finalised(pipeline, tmp_path):
    """NaN rows in an intact (checksummed) store: Stage 2 stops at the first non-finite loss, naming the
    batch's scenes and what to check, and leaves no complete entry that a rerun would reuse."""
    import json

    import numpy as np

    from walt.data.token_store import sha256_file
    from walt.stages.planner import planner_entry

    source, _ = pipeline
    for stage in ("world", "bev", "world_model", "tokens", "data"):  # the tiny world and tokens, copied
        shutil.copytree(source / "walt-outputs" / "store" / stage, tmp_path / "walt-outputs" / "store" / stage)
    from walt.stages.tokens import tokens_entry

    cfg = _cfg(tmp_path, "experiment=raw")
    store = tokens_entry(cfg.paths.store, cfg).path  # the raw planner's tokens (the shared store may hold others)
    manifest = json.loads((store / "manifest.json").read_text())
    shard = manifest["shards"][0]
    rows = np.load(store / shard["file"])
    rows[:5] = np.nan
    np.save(store / shard["file"], rows)
    shard["sha256"] = sha256_file(store / shard["file"])
    (store / "manifest.json").write_text(json.dumps(manifest))
    out = run_cli(tmp_path, "walt-train", "experiment=raw", "stage=planner", *QUIET)
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr[-3000:]
    assert "LatentPlanner: the training loss is nan at epoch 0" in out.stderr and "walt-cache verify" in out.stderr
    assert not planner_entry(cfg.paths.store, cfg).is_complete()


def test_a_damaged_token_entry_is_repaired_and_force_encodes_it_again(pipeline, tmp_path):
    """A shard of a complete token entry damaged in place: training stops naming it and what to run;
    walt-cache keeps the intact shards before it and encodes the rest, ending with the store as it was
    built; walt-cache --force encodes everything again, to the same store."""
    source, _ = pipeline
    for stage in ("world", "bev", "world_model", "data"):
        shutil.copytree(source / "walt-outputs" / "store" / stage, tmp_path / "walt-outputs" / "store" / stage)
    small = "tokens.shard_rows=64"
    out = run_cli(tmp_path, "walt-cache", small, *QUIET)
    assert out.returncode == 0, out.stderr[-3000:]
    (store,) = [p for p in (tmp_path / "walt-outputs" / "store" / "tokens").iterdir() if p.is_dir()]
    built = {p.name: p.read_bytes() for p in store.glob("tokens-*.npy")} | {
        "manifest": (store / "manifest.json").read_bytes()
    }
    assert len(built) > 3
    shard = store / "tokens-00001.npy"
    data = bytearray(shard.read_bytes())
    data[-3] ^= 0xFF
    shard.write_bytes(bytes(data))
    out = run_cli(tmp_path, "walt-train", small, "experiment=raw", "stage=planner", *QUIET)  # refused at set-up
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr[-3000:]
    assert (
        "tokens-00001.npy: checksum mismatch" in out.stderr and "run walt-cache with this run's options" in out.stderr
    )
    out = run_cli(tmp_path, "walt-cache", small, *QUIET)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "repairing it: the 64 rows before the damage are kept" in out.stdout + out.stderr
    again = {p.name: p.read_bytes() for p in store.glob("tokens-*.npy")} | {
        "manifest": (store / "manifest.json").read_bytes()
    }
    assert again == built and not store.with_name(store.name + ".partial").exists()
    out = run_cli(tmp_path, "walt-cache", small, "--force", *QUIET)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "every scene is encoded again" in out.stdout + out.stderr
    forced = {p.name: p.read_bytes() for p in store.glob("tokens-*.npy")} | {
        "manifest": (store / "manifest.json").read_bytes()
    }
    assert forced == built


def test_bad_predictions_name_the_file_the_scene_and_the_problem(tmp_path):
    import pickle

    import numpy as np

    from walt.eval.predictions import load_predictions

    good = np.zeros((8, 3))
    cases = {
        "strings": ({"s1": [["a", "b", "c"]] * 8}, "scene s1: the poses are not numbers"),
        "shape": ({"s2": np.zeros((7, 3))}, r"scene s2: expected \(8, 3\) poses, got shape \(7, 3\)"),
        "nan": ({"s3": np.where(np.eye(8, 3) > 0, np.nan, good)}, "scene s3: the poses are not finite"),
    }
    for name, (plans, message) in cases.items():
        path = tmp_path / f"{name}.pkl"
        path.write_bytes(pickle.dumps(plans))
        with pytest.raises(ValueError, match=f"{name}.pkl: {message}"):
            load_predictions(path)


class _Payload:
    def __reduce__(self):
        return (os.system, ("echo pwned",))


def test_damaged_and_unsafe_metric_caches_are_named(tmp_path):
    import lzma
    import pickle

    from walt.eval.scene import ScoringError
    from walt.eval.split import read_scene

    damaged, unsafe = tmp_path / "damaged.pkl", tmp_path / "unsafe.pkl"
    damaged.write_bytes(lzma.compress(b"x" * 100)[:40])  # a truncated lzma stream
    unsafe.write_bytes(lzma.compress(pickle.dumps(_Payload())))
    for path, kind in ((damaged, "cannot read the metric cache"), (unsafe, "UnsafePickleError")):
        with pytest.raises(ScoringError, match=f"{path.name}: cannot read the metric cache") as err:
            read_scene(path)
        assert kind in str(err.value)


def test_the_embedded_world_model_on_navsim_logs_says_what_to_do_instead(tmp_path, openscene_root):
    from walt.stages import StageContext, StageStore, get_stage, stage_plan
    from walt.utils.config import ConfigError

    cfg = _cfg(tmp_path, "data=navsim", f"paths.openscene={openscene_root}")
    assert {"world_model", "tokens"}.isdisjoint(s.name for s in stage_plan(cfg))  # not in the chain
    ctx = StageContext(StageStore(cfg.paths.store), tmp_path)
    with pytest.raises(ConfigError, match="world.kind=navsim: there is no embedded world.*world_model=external"):
        get_stage("world_model").run(cfg, ctx)


def test_the_metric_cache_metadata_names_files_that_exist_after_the_build(pipeline):
    """It used to list absolute paths under the build's ``<hash>.partial/``, gone after the rename."""
    root, _ = pipeline
    (world,) = [p for p in (root / "walt-outputs" / "store" / "world").iterdir() if p.is_dir()]
    for split in ("val", "test"):
        caches = world / "metric_cache" / split
        lines = (caches / "metadata" / "metric_cache_metadata_node_0.csv").read_text().splitlines()
        assert lines[0] == "file_name" and len(lines) > 1
        assert all(not Path(line).is_absolute() and (caches / line).is_file() for line in lines[1:])
