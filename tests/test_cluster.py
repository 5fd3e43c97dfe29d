"""Past one machine: Hydra's submitit launcher (``conf/hydra/launcher/``), tested with its local executor."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from helpers import QUIET, copy_upstream, walt_exe

pytest.importorskip("hydra_plugins.hydra_submitit_launcher", reason="the sweep extra (pip install walt[sweep])")


def _sweep(root: Path, sweep: Path, *overrides: str) -> dict[tuple[str, int], dict]:
    cmd = [walt_exe("walt-train"), "-m", "experiment=raw,walt", "seed=0", "scale=tiny", *QUIET]
    out = subprocess.run(
        [*cmd, f"hydra.sweep.dir={sweep}", *overrides], cwd=root, capture_output=True, text=True, timeout=900
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "is validated against ConfigStore schema" not in out.stderr  # walt's presets merge without a warning
    results = [json.loads(p.read_text()) for p in sweep.glob("*/results.json")]
    return {(r["experiment"], r["seeds"]["seed"]): r for r in results}


@pytest.mark.slow
def test_submitit_local_runs_each_point_as_its_own_job_to_the_basic_launchers_scores(pipeline, chain, tmp_path):
    """The tiny grid through hydra/launcher=submitit_local: one job (process, log folder) per point, in a
    store of its own that shares only the upstream entries, so every job trains its tokenizer and planner;
    the scores equal those of the same points run as plain commands in the shared store (the session's
    chains, ``walt-train experiment=<e> scale=tiny`` at seed 0: what the basic launcher runs per point)."""
    root, _ = pipeline
    basic = {}
    for experiment in ("raw", "walt"):
        r = json.loads((chain(experiment) / "results.json").read_text())
        basic[(r["experiment"], r["seeds"]["seed"])] = r
    store = copy_upstream(root, tmp_path / "store")
    sweep = tmp_path / "submitit"
    launched = _sweep(root, sweep, "hydra/launcher=submitit_local", f"paths.store={store}")
    assert sorted(launched) == sorted(basic) == [("raw", 0), ("walt", 0)]
    for key, r in launched.items():
        assert r["pdms"] == basic[key]["pdms"] and r["epdms"] == basic[key]["epdms"], key
    jobs = [d for d in (sweep / ".submitit").iterdir() if d.is_dir() and any(d.glob("*_log.out"))]
    assert len(jobs) == 2  # one submitit job per point, each with its own stdout/stderr
    assert (store / "planner").is_dir() and len(list((store / "planner").glob("*/stage.json"))) == 2


def test_popen_ddp_is_not_refused_with_a_submitit_launcher(pipeline, tmp_path):
    """trainer=ddp re-runs the command line per rank, which the basic launcher cannot (refused in one line:
    test_pipeline.py); a submitit job's tasks are its ranks, so the same sweep runs (a stage that does
    not train, on the CPU)."""
    root, _ = pipeline
    cmd = [walt_exe("walt-train"), "-m", "hydra/launcher=submitit_local", "experiment=raw", "seed=0"]
    cmd += ["trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=1", "stage=data", "scale=tiny", *QUIET]
    out = subprocess.run([*cmd, f"hydra.sweep.dir={tmp_path}"], cwd=root, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    logs = "".join(p.read_text() for p in (tmp_path / ".submitit").glob("*/*_log.*"))
    assert "stage data" in logs and "basic launcher" not in logs


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_nodes_on_localhost_run_the_chain_in_one_job_to_the_one_process_weights(pipeline, chain, tmp_path):
    """torchrun --nnodes=2 --nproc-per-node=1 (gloo, CPU), as two SLURM nodes would start one job: rank 0
    builds the stages that do not train while rank 1 waits for each entry, both ranks train the world
    model and Stage 1 together (trainer=ddp, num_nodes=2), and rank 0 alone writes the store and the
    run's record. The DDP tokenizer's losses are the one-process tokenizer's."""
    root, _ = pipeline
    exe = walt_exe("walt-train")
    common = ["experiment=walt", "scale=tiny", *QUIET]
    one = chain("walt")  # the one-process tokenizer of the same key
    store = tmp_path / "store"
    copy_upstream(root, store, ("world", "bev", "reference"))  # no training in them; everything else: built here
    port, torchrun = _free_port(), str(Path(exe).parent / "torchrun")
    ddp = ["trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=1", "trainer.num_nodes=2"]
    procs = []
    for rank in (0, 1):
        cmd = [torchrun, "--nnodes=2", "--nproc-per-node=1", f"--node-rank={rank}", "--master-addr=127.0.0.1"]
        cmd += [f"--master-port={port}", exe, *common, *ddp, f"paths.store={store}"]
        cmd += ["stage=all", f"hydra.run.dir={tmp_path / f'node{rank}'}", "planner.train.epochs=1"]
        procs.append(subprocess.Popen(cmd, cwd=root, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    outs = [p.communicate(timeout=900)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], "\n".join(o[-3000:] for o in outs)
    assert (tmp_path / "node0" / "results.json").is_file() and not (tmp_path / "node1" / "results.json").exists()
    assert "rank 0 builds it; this rank waits" in outs[1]

    want = json.loads((one / "stages.json").read_text())["stages"]["tokenizer"]["path"]
    single = json.loads((Path(want) / "metrics.json").read_text())["metrics"]
    (entry,) = list((store / "tokenizer").glob("*/metrics.json"))
    two = json.loads(entry.read_text())["metrics"]
    for key in ("train/loss", "train/rec", "train/align", "val/rec", "val/align", "val/ade"):
        assert two[key] == pytest.approx(single[key], rel=1e-3, abs=1e-5), key
    assert len(list(store.glob("*/*.partial"))) == 0  # every entry finalised, by rank 0


def _job_logs(sweep: Path) -> str:
    return "".join(p.read_text() for p in sorted((sweep / ".submitit").glob("*/*_log.*")))


def _weights(entry: Path) -> dict:
    import torch

    return torch.load(entry / "tokenizer.pt", map_location="cpu", weights_only=False)["state_dict"]


@pytest.mark.slow
def test_a_warned_submitit_job_checkpoints_is_requeued_and_reaches_the_uninterrupted_weights(pipeline, chain, tmp_path):
    """SLURM's warning (submitit's USR2) reaches a local submitit job in epoch 1 of Stage 1, without step
    checkpoints: the stage writes last.ckpt after the step in progress, submitit requeues the job, and the
    requeued job resumes two batches into epoch 1, ending with the uninterrupted tokenizer's weights."""
    import os

    import torch

    root, _ = pipeline
    common = ["experiment=walt", "seed=0", "stage=tokenizer", "scale=tiny", *QUIET]
    one = chain("walt")  # the uninterrupted tokenizer of the same key
    store = copy_upstream(root, tmp_path / "store")
    marker, sweep = tmp_path / "warned", tmp_path / "sweep"
    warn = f"+callbacks.warn={{_target_:helpers.WarnOnce,task:TokenizerPretraining,marker:'{marker}',batch:0}}"
    tests = str(Path(__file__).resolve().parent)
    env = os.environ | {"PYTHONPATH": os.pathsep.join(filter(None, [tests, os.environ.get("PYTHONPATH")]))}
    cmd = [walt_exe("walt-train"), "-m", "hydra/launcher=submitit_local", *common, f"paths.store={store}", warn]
    out = subprocess.run(
        [*cmd, f"hydra.sweep.dir={sweep}"], cwd=root, capture_output=True, text=True, timeout=600, env=env
    )
    assert out.returncode == 0, out.stderr[-3000:]
    logs = _job_logs(sweep)
    assert marker.is_file() and "SIGUSR2: writing last.ckpt after this step" in logs
    assert "this job is preempted" in logs and "Requeued job" in logs  # submitit's own lines
    assert "2 batches into epoch 1" in logs  # the checkpoint written at the warning, not epoch 0's end
    want = json.loads((one / "stages.json").read_text())["stages"]["tokenizer"]["path"]
    (entry,) = [p.parent for p in (store / "tokenizer").glob("*/stage.json")]
    a, b = _weights(Path(want)), _weights(entry)
    assert a.keys() == b.keys()
    for name in a:
        assert torch.allclose(a[name].float(), b[name].float(), atol=1e-6), name


def test_two_launched_jobs_that_need_one_upstream_entry_build_it_once(tmp_path):
    """Two submitit jobs (seed 0 and 1) start at once on an empty store, and both need the embedded world:
    one builds it, the other waits on the entry's lock (or finds it built) and uses the same entry."""
    sweep, store = tmp_path / "sweep", tmp_path / "store"
    cmd = [walt_exe("walt-train"), "-m", "hydra/launcher=submitit_local", "seed=0,1", "stage=world", "scale=tiny"]
    cmd += [*QUIET, f"paths.store={store}", f"hydra.sweep.dir={sweep}"]
    out = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    logs = _job_logs(sweep)
    assert logs.count("generating the embedded world") == 1, logs[-3000:]
    assert "is validated against ConfigStore schema" not in logs  # walt's presets merge without a warning
    records = [json.loads(p.read_text())["stages"] for p in sweep.glob("*/stages.json")]
    assert len(records) == 2 and records[0]["world"]["path"] == records[1]["world"]["path"]
    assert len([p for p in (store / "world").iterdir() if p.is_dir()]) == 1
