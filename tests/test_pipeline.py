"""The whole pipeline from the command line: every experiment, results.json, early failures, DDP,
resume, sweeps with walt-report, and stage reuse (tiny scale, one shared tiny world)."""

from __future__ import annotations

import json
from pathlib import Path

import lightning as L
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from walt._conf import config_dir
from walt.experiments import EXPERIMENTS

from helpers import run_cli, walt_train


@pytest.fixture(scope="module")
def root(tiny_root) -> Path:
    return tiny_root


def _latest_results(root: Path) -> dict:
    runs = sorted((root / "walt-outputs" / "logs" / "all" / "runs").glob("*/results.json"))
    return json.loads(runs[-1].read_text())


@pytest.mark.slow
@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_experiment_runs_end_to_end_and_writes_results(chain, experiment):
    r = json.loads((chain(experiment) / "results.json").read_text())
    assert r["experiment"] == experiment and r["seeds"] == {"seed": 0, "world": 0, "world_model": 0}
    for key in ("pdms", "epdms", "open_loop", "flops", "stage_seconds", "stage_hashes", "config", "packages"):
        assert r[key], key
    assert 0 <= r["pdms"]["pdms"] <= 1 and 0 <= r["epdms"]["epdms"] <= 1 and r["open_loop"]["val"]["ade"] > 0
    assert r["flops"]["raw_step"] > 0 and {"human", "constant_velocity"} <= set(r["baselines"])
    stages = {"world", "world_model", "tokens", "planner", "reference", "eval"}
    assert stages <= set(r["stage_hashes"]) and (experiment == "raw" or experiment == "blind") != (
        "tokenizer" in r["stage_hashes"]
    )
    assert r["config"]["experiment_name"] == experiment


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["experiment=nope"], "Could not find 'experiment/nope'"),
        (["experiment=repa", "tokenizer.model.num_tokens=3"], "8 waypoints do not split into 3 tokens"),
        (["experiment=walt", "planner.model.cond_pool=[3,3]"], "does not divide the world model"),
        (["experiment=raw", "planner/objective=repa"], "JEPA-Traj tokenizer"),
        (["experiment=walt", "eval.version=v3"], "expected one of v1, v2, both"),
    ],
)
def test_bad_combinations_fail_before_any_work(tmp_path, overrides, message):
    out = run_cli(tmp_path, "walt-train", *overrides, "scale=tiny")
    assert out.returncode != 0 and message in out.stderr + out.stdout
    assert not (tmp_path / "walt-outputs" / "store").exists()  # nothing was built


def test_a_multirun_with_popen_ddp_is_refused(tmp_path):
    out = run_cli(tmp_path, "walt-train", "-m", "experiment=raw", "seed=0,1", "trainer=ddp", "scale=tiny")
    assert out.returncode == 2 and "ddp_spawn" in out.stderr and "basic launcher" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr  # one line, no traceback


@pytest.mark.slow
def test_a_second_run_trains_nothing(root, chain):
    first = json.loads((chain("raw") / "results.json").read_text())
    store = root / "walt-outputs" / "store"
    before = {p: p.stat().st_mtime_ns for p in store.glob("*/*/stage.json")}
    walt_train(root, "experiment=raw", "eval.progress=false")
    after = {p: p.stat().st_mtime_ns for p in store.glob("*/*/stage.json")}
    second = _latest_results(root)
    assert after == before  # no entry built or rebuilt
    assert second["pdms"] == first["pdms"] and second["stage_hashes"] == first["stage_hashes"]
    assert second["stage_seconds"]["planner"] < 5.0


@pytest.mark.slow
def test_a_sweep_and_walt_report(root):
    sweep = root / "sweep"
    args = ["-m", "experiment=raw,blind", "seed=0,1", "scale=tiny", f"hydra.sweep.dir={sweep}"]
    args += ["trainer.enable_progress_bar=false", "eval.progress=false", "data.progress=false"]
    out = run_cli(root, "walt-train", *args)
    assert out.returncode == 0, out.stderr[-3000:]
    assert len(list(sweep.glob("*/results.json"))) == 4
    out = run_cli(root, "walt-report", str(sweep), "--bootstrap", "200")
    assert out.returncode == 0, out.stderr[-3000:]
    text = (sweep / "report.md").read_text()
    assert "Table 3" in text and "Table 2" in text and "| raw | 2 |" in text and "| blind | 2 |" in text
    assert (
        "| human |" in text and "Paired difference to raw" in text and "| blind | raw | 2 | " in text.split("Paired")[1]
    )
    assert "Δ EC" in text and "half-width" in text
    out = run_cli(  # the same runs against another baseline, from two roots
        root, "walt-report", str(sweep), str(root / "nothing-here"), "--baseline", "blind", "--out", str(root / "b.md")
    )
    assert out.returncode == 0, out.stderr[-3000:]
    paired = (root / "b.md").read_text().split("Paired difference to blind")[1]
    assert "| raw | blind | 2 | " in paired and "\n| blind |" not in paired.split("## FLOPs")[0]


def _cfg(root: Path, *overrides: str):
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        return compose("train", overrides=[f"paths.root={root / 'walt-outputs'}", "scale=tiny", *overrides])


class StopAfterFirstEpoch(L.Callback):
    def on_train_epoch_end(self, trainer, pl_module):
        trainer.should_stop = True  # after the epoch's checkpoint, like a job killed at that boundary


def _straight_and_resumed(build, dm, tmp_path: Path, extra=lambda: ()):
    """The task ``build()`` makes, fitted 3 epochs straight, and fitted 1 epoch, stopped, then resumed
    from that checkpoint to 3 epochs (``extra()``: more callbacks of every fit)."""
    from walt.tasks.callbacks import ResumeCheckpoint  # what the stages resume from: a checkpoint per epoch

    def fit(dirpath: Path, callbacks=(), ckpt=None):
        torch.manual_seed(0)
        task = build()
        dirpath.mkdir(parents=True, exist_ok=True)
        trainer = L.Trainer(
            accelerator="cpu",
            max_epochs=3,
            enable_checkpointing=False,
            logger=False,
            enable_progress_bar=False,
            enable_model_summary=False,
            num_sanity_val_steps=0,
            limit_val_batches=0,
            callbacks=[ResumeCheckpoint(dirpath / "last.ckpt"), *callbacks, *extra()],
        )
        trainer.fit(task, dm, ckpt_path=ckpt)
        return task

    straight = fit(tmp_path / "a")
    fit(tmp_path / "b", [StopAfterFirstEpoch()])
    return straight, fit(tmp_path / "b", ckpt=str(tmp_path / "b" / "last.ckpt"))


@pytest.mark.slow
def test_an_interrupted_planner_resumes_to_the_same_weights(pipeline, tmp_path):
    """Checkpoints carry optimiser, scheduler and loop state; the draws are keyed, so no RNG state is needed."""
    from walt.stages.planner import build_planner

    root, _ = pipeline  # the tiny world and its tokens
    cfg = _cfg(root, "experiment=raw")
    dm = instantiate(cfg.data, batch_size=16, progress=False)
    dm.setup()
    build = lambda: build_planner(cfg, dm.token_source.token_shape[-1], dm.token_source.grid, None)  # noqa: E731
    straight, resumed = _straight_and_resumed(build, dm, tmp_path)
    for (name, p), q in zip(straight.net.named_parameters(), resumed.net.parameters(), strict=True):
        assert torch.allclose(p, q, atol=1e-6), name


@pytest.mark.slow
@pytest.mark.parametrize("ema", [None, 0.9])
def test_an_interrupted_tokenizer_resumes_to_the_same_weights(pipeline, tmp_path, ema):
    """Stage 1 of walt (batches of same-log groups, the logit scale's own learning rate, masked z_sem), also
    with an EMA of its weights (the average is in the checkpoint): a run stopped after its first epoch and
    resumed from its checkpoint ends with the straight run's weights."""
    from walt.stages.tokenizer import build_task, weight_averaging

    root, _ = pipeline  # the tiny world and its tokens
    cfg = _cfg(root, "experiment=walt")
    dm = instantiate(cfg.data, batch_size=16, group_size=4, progress=False)
    dm.setup()
    build = lambda: build_task(cfg, tuple(dm.token_source.token_shape))  # noqa: E731
    straight, resumed = _straight_and_resumed(build, dm, tmp_path, lambda: weight_averaging(ema))
    for (name, p), q in zip(straight.named_parameters(), resumed.parameters(), strict=True):
        assert torch.allclose(p, q, atol=1e-6), name
