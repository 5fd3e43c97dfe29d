"""A user's mistakes, through the command line: each ends in one line on stderr with exit code 2 that
names the key, file or scene and says what to do; and messages that say what is true."""

from __future__ import annotations

import errno
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from helpers import QUIET, copy_run_entries, copy_upstream, run_cli, walt_exe


def _run(cwd: Path, app: str, *args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    return subprocess.run([walt_exe(app), *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)


def _one_line(out: subprocess.CompletedProcess, *says: str) -> str:
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and len(lines) == 1, out.stderr[-3000:]
    for text in says:
        assert text in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def own_root(pipeline, tmp_path_factory) -> Path:
    """A folder whose store holds copies of the tiny pipeline's upstream entries (these tests add planners
    that the shared store's other tests must not see)."""
    root = tmp_path_factory.mktemp("errors")
    copy_upstream(pipeline[0], root / "walt-outputs" / "store")
    return root


@pytest.fixture(scope="module")
def test_plans(own_root, pipeline, chain) -> Path:
    """Plans of the tiny world's test split, by the raw planner (``walt-train experiment=raw``), whose entries
    ``own_root``'s store then holds too."""
    run_dir = chain("raw")
    copy_run_entries(run_dir, pipeline[0] / "walt-outputs" / "store", own_root / "walt-outputs" / "store")
    return run_dir / "plans" / "test.npz"


def test_a_plans_file_of_the_wrong_shape_is_named_in_one_line(pipeline, tmp_path):
    root, _ = pipeline
    bad = tmp_path / "bad.npz"
    np.savez(bad, tokens=np.array(["a", "b"]), poses=np.zeros((2, 4, 3)))
    _one_line(run_cli(root, "walt-eval", f"predictions={bad}", "scale=tiny", *QUIET), str(bad), "(2, 8, 3)")


def test_plans_of_another_split_or_another_world_say_which_overrides_to_give(own_root, test_plans):
    root = own_root
    plans = test_plans
    out = run_cli(root, "walt-eval", f"predictions={plans}", "eval.split=val", "scale=tiny", *QUIET)
    _one_line(out, "of split val have no plan", "all 30 plans are of split test: score them with eval.split=test")
    out = run_cli(root, "walt-eval", f"predictions={plans}", "version=v2", *QUIET)  # scale=tiny left out
    _one_line(out, str(plans), "scored in the world they were planned in", "is not built in", "(e.g. scale=tiny)")


def test_walt_analyze_on_a_folder_without_runs(tmp_path):
    _one_line(run_cli(tmp_path, "walt-analyze", str(tmp_path)), "no results.json below it", "walt-train experiment=")


def test_one_stage_on_an_empty_store_says_to_run_the_chain_and_leaves_nothing(tmp_path):
    out = run_cli(tmp_path, "walt-train", "experiment=jepa", "stage=tokenizer", "scale=tiny", *QUIET)
    _one_line(out, "stage=tokenizer reads the embedded world", "is not built in", "run the chain (stage=all)")
    assert not (tmp_path / "walt-outputs" / "store").exists()


def test_walt_cache_verify_has_its_own_help_and_names_a_folder_that_is_no_store(tmp_path):
    out = run_cli(tmp_path, "walt-cache", "verify", "--help")
    assert out.returncode == 0 and "usage: walt-cache verify" in out.stdout and "store" in out.stdout
    _one_line(run_cli(tmp_path, "walt-cache", "verify", str(tmp_path)), str(tmp_path), "no token store here")


def test_walt_report_says_what_its_options_are(tmp_path):
    out = run_cli(tmp_path, "walt-report", "--help")
    assert (
        out.returncode == 0
        and "resamples of the log bootstrap" in out.stdout
        and "bootstrap's random seed" in out.stdout
    )


def test_a_full_disk_is_one_line_naming_the_entry_the_space_and_the_fix(tmp_path, capsys):
    """As a 6 MB tmpfs ends the world-model stage: the write of a checkpoint fails with ENOSPC."""
    from walt.cli.app import one_line_errors

    partial = tmp_path / "store" / "world_model" / "abc.partial"
    (partial / "checkpoints").mkdir(parents=True)
    (partial / "checkpoints" / "previous.ckpt").write_bytes(b"x" * 2_000_000)
    target = partial / "checkpoints" / ".last.ckpt.tmp"
    with pytest.raises(SystemExit) as stop, one_line_errors("walt-train"):
        raise OSError(errno.ENOSPC, "No space left on device", str(target))
    assert stop.value.code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert f"no space left on the device writing {target}" in line and f"{partial} holds 2.0 MB so far" in line
    assert "MB free there" in line and "paths.root=" in line and "resumes" in line
    with pytest.raises(OSError), one_line_errors("walt-train"):  # any other OSError is a bug: its traceback stays
        raise OSError(errno.EIO, "I/O error", str(target))


def test_store_files_honour_the_umask(tmp_path):
    from walt.utils.io import atomic_write_json

    old = os.umask(0o027)
    try:
        atomic_write_json(tmp_path / "metrics.json", {"a": 1})
    finally:
        os.umask(old)
    assert (tmp_path / "metrics.json").stat().st_mode & 0o777 == 0o640  # group-readable, not mkstemp's 0600


def test_a_run_that_reuses_a_trained_entry_links_its_curves_and_prints_lightnings_lines_once(own_root, tmp_path):
    """Two runs of one planner: the first trains it (its TensorBoard curves in its folder), the second
    reuses the entry and gets a link to those curves, so TensorBoard over both folders shows them twice."""
    root = own_root
    args = ["experiment=raw", "stage=planner", "seed=5", "scale=tiny", "planner.train.epochs=1", *QUIET]
    first = _run(root, "walt-train", *args, f"hydra.run.dir={tmp_path / 'first'}")
    assert first.returncode == 0, first.stderr[-3000:]
    assert (first.stdout + first.stderr).count("Seed set to 5") == 1  # not once by Lightning, once by Hydra
    again = _run(root, "walt-train", *args, f"hydra.run.dir={tmp_path / 'again'}")
    assert again.returncode == 0, again.stderr[-3000:]
    trained, link = tmp_path / "first" / "tb" / "planner_raw", tmp_path / "again" / "tb" / "planner_raw"
    assert trained.is_dir() and not trained.is_symlink() and any(trained.glob("events.out.tfevents.*"))
    assert link.is_symlink() and link.resolve() == trained.resolve()
    entry = json.loads((tmp_path / "again" / "stages.json").read_text())["stages"]["planner"]["path"]
    assert json.loads((Path(entry) / "logs.json").read_text())["log_dirs"] == [str(trained.resolve())]


def test_an_external_world_model_without_its_store_is_named_before_any_stage_runs(tmp_path):
    out = run_cli(tmp_path, "walt-train", "world_model=external", "stage=tokens", "scale=tiny", *QUIET)
    _one_line(out, "world_model.store: no value (???): give one")
    assert not (tmp_path / "walt-outputs" / "store").exists()


def test_plans_without_scores_on_the_embedded_world_say_which_stage_scores_them(own_root, test_plans, tmp_path):
    out = run_cli(
        own_root, "walt-train", "experiment=raw", "stage=plan", "scale=tiny", *QUIET, f"hydra.run.dir={tmp_path}"
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "not scored by stage=plan: stage=eval (or stage=all) scores these plans" in out.stdout
    assert "real logs" not in out.stdout and json.loads((tmp_path / "results.json").read_text())["pdms"] is None


def test_fewer_previews_than_asked_say_why(own_root, tmp_path):
    out = run_cli(
        own_root, "walt-synth", "preview=8", "scale=tiny", "world.progress=false", f"hydra.run.dir={tmp_path}"
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "6 previews in" in out.stdout and "(one per log: split val has 6 logs)" in out.stdout
    assert len(list((tmp_path / "preview").glob("*.png"))) == 6
