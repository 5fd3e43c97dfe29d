"""What a Lightning + Hydra user reaches for (lightning-hydra-template's conventions), through the command
line at the tiny scale: ``ckpt_path=``, the ``debug`` group, ``logger=wandb|mlflow``, ``hparams_search=optuna``
and the callback configs."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest
import torch
import yaml

from helpers import QUIET as HELPER_QUIET
from helpers import copy_run_entries, copy_upstream, run_cli, walt_exe

QUIET = ["scale=tiny", "plan.progress=false", *HELPER_QUIET]


def _run(cwd: Path, app: str, *args: str, env: dict | None = None, timeout: int = 600) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"} | (env or {})
    return subprocess.run(
        [walt_exe(app), *args, *QUIET], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env
    )


@pytest.fixture(scope="module")
def root(pipeline, tmp_path_factory) -> Path:
    """A folder whose store holds copies of the tiny pipeline's upstream entries: these tests add planners,
    fine-tuned and debug entries that the shared store's other tests must not see."""
    root = tmp_path_factory.mktemp("conventions")
    copy_upstream(pipeline[0], root / "walt-outputs" / "store")
    return root


def _cli(cwd: Path, app: str, *args: str) -> subprocess.CompletedProcess:
    """``_run`` in this process (``helpers.run_cli``): for a command that needs no process of its own."""
    return run_cli(cwd, app, *args, *QUIET)


def _ok(out: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert out.returncode == 0, out.stderr[-3000:]
    return out


@pytest.fixture(scope="module")
def raw_run(root, pipeline, chain) -> Path:
    """experiment=raw through the whole chain: its run folder (results.json, stages.json), whose entries
    ``root``'s store holds too."""
    run_dir = chain("raw")
    copy_run_entries(run_dir, pipeline[0] / "walt-outputs" / "store", root / "walt-outputs" / "store")
    return run_dir


def _stages(run_dir: Path) -> dict:
    return json.loads((run_dir / "stages.json").read_text())["stages"]


def test_walt_eval_with_ckpt_path_scores_that_planner_and_names_it(root, raw_run, tmp_path):
    ckpt = Path(_stages(raw_run)["planner"]["path"]) / "checkpoints" / "last.ckpt"
    _ok(_cli(root, "walt-eval", f"ckpt_path={ckpt}", f"hydra.run.dir={tmp_path}"))
    given, trained = (json.loads((d / "results.json").read_text()) for d in (tmp_path, raw_run))
    assert given["pdms"] == trained["pdms"] and given["epdms"] == trained["epdms"]  # the same planner's plans
    assert given["checkpoint"]["path"] == str(ckpt) and given["checkpoint"]["use"] == "planner"
    assert len(given["checkpoint"]["sha256"]) == 64 and trained["checkpoint"] is None


def test_ckpt_path_fine_tunes_a_planner_from_the_checkpoints_weights(root, raw_run, tmp_path):
    """At a learning rate of 1e-30 fine-tuning moves nothing: the new entry holds the checkpoint's network."""
    trained = Path(_stages(raw_run)["planner"]["path"])
    ckpt = trained / "checkpoints" / "last.ckpt"
    args = ["experiment=raw", "stage=planner", f"ckpt_path={ckpt}", "planner.optim.lr=1e-30", "planner.train.epochs=1"]
    _ok(_cli(root, "walt-train", *args, f"hydra.run.dir={tmp_path}"))
    tuned = Path(_stages(tmp_path)["planner"]["path"])
    assert tuned != trained and len(json.loads((tuned / "stage.json").read_text())["inputs"]["init"]) == 64
    a = torch.load(ckpt, map_location="cpu", weights_only=False)["state_dict"]
    b = torch.load(tuned / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)["state_dict"]
    net = [k for k in a if k.startswith("net.")]
    assert net and all(torch.allclose(a[k], b[k], atol=1e-12) for k in net)
    assert json.loads((tmp_path / "results.json").read_text())["checkpoint"]["use"] == "fine-tuned from"


def test_ckpt_path_of_another_task_or_no_file_is_one_line(root, tmp_path):
    world_model = next((root / "walt-outputs" / "store" / "world_model").glob("*/checkpoints/*.ckpt"))
    for path, says in ((world_model, "not a Stage 2 planner's"), (tmp_path / "none.ckpt", "no such file")):
        out = run_cli(root, "walt-eval", f"ckpt_path={path}", f"hydra.run.dir={tmp_path}", *QUIET)
        lines = out.stderr.strip().splitlines()
        assert out.returncode == 2 and len(lines) == 1 and says in lines[0], out.stderr[-2000:]


def test_debug_fdr_runs_the_chain_on_one_batch_into_entries_a_normal_run_never_reuses(root, tmp_path):
    """`+trainer.fast_dev_run=true` is refused (its entry would pass for a finished one); `debug=fdr` trains
    one batch per stage into entries keyed and marked as debug, and the normal run of the same seed trains
    its own tokenizer for its epochs."""
    fdr = _ok(_cli(root, "walt-train", "experiment=walt", "debug=fdr", "seed=6", f"hydra.run.dir={tmp_path / 'fdr'}"))
    assert "fast_dev_run" in fdr.stdout  # Lightning's line, which the normal run below must not print
    debug = _stages(tmp_path / "fdr")
    for stage in ("world_model", "tokenizer", "planner"):
        entry = Path(debug[stage]["path"])
        assert json.loads((entry / "stage.json").read_text())["config"]["debug"]["name"] == "fdr", stage
        assert json.loads((entry / "metrics.json").read_text())["debug"]["trainer"]["fast_dev_run"] is True
    normal = _ok(
        _cli(root, "walt-train", "experiment=walt", "seed=6", "stage=tokenizer", f"hydra.run.dir={tmp_path / 'n'}")
    )
    tokenizer = Path(_stages(tmp_path / "n")["tokenizer"]["path"])
    assert tokenizer != Path(debug["tokenizer"]["path"]) and "fast_dev_run" not in normal.stdout
    metrics = json.loads((tokenizer / "metrics.json").read_text())
    assert "debug" not in metrics and "debug" not in json.loads((tokenizer / "stage.json").read_text())["config"]


@pytest.mark.parametrize("logger", ["wandb", "mlflow"])
def test_logger_wandb_and_mlflow_write_their_runs_offline(root, tmp_path, logger):
    pytest.importorskip(logger, reason=f"the {logger} extra (pip install walt[{logger}])")
    env = {"WANDB_MODE": "offline", "WANDB_SILENT": "true", "WANDB_DIR": str(tmp_path)}
    seed = {"wandb": 8, "mlflow": 9}[logger]  # each logger's own planner: a reused entry would log nothing
    args = ["experiment=raw", "stage=planner", f"seed={seed}", "planner.train.epochs=1", f"logger={logger}"]
    _ok(_run(root, "walt-train", *args, f"hydra.run.dir={tmp_path / 'run'}", env=env))
    if logger == "wandb":
        (run,) = list((tmp_path / "run" / "wandb").glob("offline-run-*"))
        assert any(run.glob("*.wandb"))
    else:
        from mlflow.tracking import MlflowClient

        client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'run' / 'mlflow.db'}")
        (run,) = client.search_runs([client.get_experiment_by_name("walt").experiment_id])
        assert run.info.run_name == "planner_raw" and any(k.startswith("train/") for k in run.data.metrics)


def test_hparams_search_returns_the_metric_the_optuna_sweeper_minimises(root, tmp_path):
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper", reason="the sweep extra (pip install walt[sweep])")
    args = ["hparams_search=optuna", "experiment=raw", "hydra.sweeper.n_trials=2", "planner.train.epochs=1"]
    _ok(_cli(root, "walt-train", *args, f"hydra.sweep.dir={tmp_path}"))
    trials = [json.loads(p.read_text()) for p in tmp_path.glob("*/results.json")]
    best = yaml.safe_load((tmp_path / "optimization_results.yaml").read_text())
    assert len(trials) == 2 and best["best_value"] == min(t["open_loop"]["val"]["ade"] for t in trials)


def test_early_stopping_is_keyed_and_a_model_summary_is_not(tmp_path):
    from hydra import compose, initialize_config_dir

    from walt._conf import config_dir
    from walt.stages.planner import planner_entry

    def entry(*overrides):
        with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
            cfg = compose("train", overrides=[f"paths.root={tmp_path}", "scale=tiny", "experiment=raw", *overrides])
        return planner_entry(cfg.paths.store, cfg).hash

    plain = entry()
    assert entry("callbacks=model_summary") == plain  # it only watches the fit
    assert entry("callbacks=early_stopping") != plain  # it decides when training ends
    assert entry("debug=limit") != plain and entry("debug=limit") != entry("debug=overfit")
