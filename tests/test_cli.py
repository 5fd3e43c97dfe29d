"""``walt-train`` as a user runs it: from another folder, through the console script."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import run_cli

WALT_TRAIN = shutil.which("walt-train") or str(Path(sys.executable).parent / "walt-train")


def _run(args, cwd, env=None):
    return subprocess.run(
        [WALT_TRAIN, *args], cwd=cwd, capture_output=True, text=True, timeout=300, env={**os.environ, **(env or {})}
    )


def test_help_from_another_folder(tmp_path):
    out = _run(["--help"], tmp_path)
    assert out.returncode == 0, out.stderr
    assert "walt-train" in out.stdout and "stage=<name>" in out.stdout
    assert "data " in out.stdout and "trainer: cpu, ddp, ddp_cpu, default, gpu" in out.stdout
    assert "scale: default, paper, tiny" in out.stdout


HELP = {
    "walt-synth": ["preview=N", "world.seed=S", "Example: walt-synth"],
    "walt-cache": ["walt-cache verify", "tokens.dtype", "Example: walt-cache"],
    "walt-eval": ["predictions=FILE", "version=v1|v2|both", "Example: walt-eval"],
}


def test_the_commands_import_neither_lightning_nor_scipy_signal_before_they_work():
    """Lightning (about 5 s) and scipy.signal (about 1.5 s) are imported where a stage trains or a plan is
    scored, never by a command's module: `--help` and a mistyped override answer in the time torch and Hydra
    take (experiments/results/cli_startup.md)."""
    apps = ["train", "eval", "report", "analyze", "synth", "cache"]
    probe = "import sys\n" + "".join(f"import walt.cli.{a}\n" for a in apps)
    probe += "print(sorted(m for m in ('lightning', 'scipy.signal') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]"


def test_every_cli_prints_its_own_help(tmp_path):
    for command, options in HELP.items():
        out = run_cli(tmp_path, command, "--help")
        assert out.returncode == 0, out.stderr
        assert out.stdout.startswith(f"{command}:") and "walt-train:" not in out.stdout
        for option in options:
            assert option in out.stdout, (command, option)


def test_stage_data_from_another_folder(tmp_path, openscene_root):
    out = _run(
        ["stage=data", "data=navsim", "scale=tiny", f"paths.openscene={openscene_root}", "data.progress=false"],
        tmp_path,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    (entry,) = [p for p in (tmp_path / "walt-outputs" / "store" / "data").iterdir() if p.is_dir()]
    summary = json.loads((entry / "summary.json").read_text())
    # conftest: 8 trainval logs and 3 test logs of 40 frames, 27 scenes each with frame_interval = 1
    assert summary["train"]["logs"] == 8 and summary["train"]["scenes"] == 8 * 27
    assert summary["test"]["scenes"] == 3 * 27
    assert sum(summary["test"]["behavior"].values()) == 3 * 27
    assert (entry / "summary.png").stat().st_size > 1000
    (run,) = (tmp_path / "walt-outputs" / "logs" / "data" / "runs").iterdir()
    record = json.loads((run / "stages.json").read_text())
    assert record["stages"]["data"]["hash"] == entry.name and (run / "data_summary.md").is_file()
    # a second run reuses the stored summary (same hash, no second entry)
    again = _run(["stage=data", "data=navsim", f"paths.openscene={openscene_root}", "data.progress=false"], tmp_path)
    assert again.returncode == 0
    assert [p.name for p in (tmp_path / "walt-outputs" / "store" / "data").iterdir() if p.is_dir()] == [entry.name]


def test_bad_input_fails_with_a_clear_message(tmp_path, openscene_root):
    out = run_cli(tmp_path, "walt-train", "stage=nope")
    assert out.returncode != 0 and "unknown stage 'nope'; known stages: all, world, data, world_model, " in out.stderr
    out = run_cli(tmp_path, "walt-train", "stage=data", "data=navsim", f"paths.openscene={tmp_path}/missing")
    assert out.returncode != 0 and "log directory" in out.stderr and "does not exist" in out.stderr


def test_a_bad_value_fails_at_start_up_in_one_line(tmp_path):
    out = _run(["planner.train.epochs=two", "scale=tiny"], tmp_path)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last == "walt-train: error: planner.train.epochs='two': expected an integer >= 1"
    assert not (tmp_path / "walt-outputs" / "store").exists()  # no stage started


@pytest.mark.slow
def test_wheel_ships_its_configs(tmp_path):
    """Build the wheel, install it into a bare folder and run walt-train from there."""
    repo = Path(__file__).resolve().parents[1]
    build = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path / "dist"),
            str(repo),
        ],
        capture_output=True,
        text=True,
    )
    assert build.returncode == 0, build.stderr
    (wheel,) = (tmp_path / "dist").glob("walt-*.whl")
    target = tmp_path / "site"
    install = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
        capture_output=True,
        text=True,
    )
    assert install.returncode == 0, install.stderr
    assert (target / "walt" / "conf" / "train.yaml").is_file()
    code = "import walt._conf as c, walt.cli.train as t; print(c.config_dir()); t.main()"
    out = subprocess.run(
        [sys.executable, "-c", code, "--help"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(target)},
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[0] == str(target / "walt" / "conf")
    assert "Stages (stage=<name>)" in out.stdout


@pytest.mark.slow
def test_multirun_sweeps_seeds(tmp_path, openscene_root):
    args = ["-m", "stage=data", "data=navsim", "seed=0,1", f"paths.openscene={openscene_root}", "data.progress=false"]
    out = run_cli(tmp_path, "walt-train", *args)  # in this process: the console script is the other tests'
    assert out.returncode == 0, out.stderr[-3000:]
    (sweep,) = (tmp_path / "walt-outputs" / "logs" / "data" / "multiruns").iterdir()
    assert sorted(p.name for p in sweep.iterdir() if p.is_dir()) == ["data=navsim,seed=0", "data=navsim,seed=1"]
    assert all((sweep / f"data=navsim,seed={s}" / "stages.json").is_file() for s in (0, 1))


CLOSED = [  # (overrides, what the one line says): a key no schema declares is refused, with or without `+`
    (["experiment=ae", "tokenizer.lamda_align=0.1"], "tokenizer.lamda_align is not a setting (did you mean"),
    (["experiment=ae", "+tokenizer.lamda_align=0.1"], "tokenizer.lamda_align: not a setting of tokenizer"),
    (["experiment=walt", "tokenizer.train.epocs=3"], "did you mean tokenizer.train.epochs?"),
    (
        ["experiment=ae", "planner.repa.weight=0.3"],
        "planner.repa.weight is not a setting (exists with planner/objective=repa)",
    ),
    (["experiment=walt", "+trainer.fast_dev_run=true", "seed=6", "stage=tokenizer"], "trainer.fast_dev_run"),
    (["experiment=walt", "+trainer.max_epochs=1"], "trainer.max_epochs: refused: it changes what a stage trains"),
    (["experiment=walt", "+trainer.limit_train_batches=2"], "trainer.limit_train_batches: refused"),
]


@pytest.mark.parametrize(("args", "says"), CLOSED, ids=[a[-1] for a, _ in CLOSED])
def test_overrides_are_closed(tmp_path, args, says):
    """Hydra's hint `+key=value` adds a key; walt refuses it at start-up, in one line, before anything is
    stored (a `+trainer.fast_dev_run=true` tokenizer was once stored as a finished one)."""
    out = run_cli(tmp_path, "walt-train", *args, "scale=tiny")
    assert out.returncode == 2, out.stderr[-2000:]
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0], out.stderr
    assert not (tmp_path / "walt-outputs" / "store").exists()


def test_a_command_run_in_the_tests_process_leaves_no_state_behind(tmp_path):
    """helpers.run_cli restores what a command changes (Hydra's run config, the loggers, the environment,
    the working folder), so the tests after it compose and log as before."""
    import logging

    from hydra.core.hydra_config import HydraConfig

    before = (HydraConfig.initialized(), logging.getLogger().handlers[:], dict(os.environ), os.getcwd())
    hydra_cfg = HydraConfig.instance().cfg
    out = run_cli(tmp_path, "walt-train", "experiment=walt", "stage=tokenizer", "scale=tiny")  # refused: no world
    assert out.returncode == 2 and "is not built in" in out.stderr
    assert (HydraConfig.initialized(), logging.getLogger().handlers, dict(os.environ), os.getcwd()) == before
    assert HydraConfig.instance().cfg is hydra_cfg  # else ${hydra:runtime.output_dir} resolves to that run's
