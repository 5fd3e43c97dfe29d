"""walt-report's paired differences on hand-made per-scene scores."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from walt.cli.report import difference_of_differences, paired_difference

FIELDS = ("token", "log_name", "v1_pdms", "v2_ec")


class FakeRun:
    def __init__(self, path: Path, rows: list[tuple]):
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(FIELDS)
            w.writerows(rows)
        self.scenes = path

    def scene_rows(self):
        with open(self.scenes, newline="") as f:
            return {row["token"]: row for row in csv.DictReader(f)}


def test_paired_differences_skip_scenes_without_a_value_and_pair_by_seed_and_scene(tmp_path):
    base = [("a", "log0", 0.5, ""), ("b", "log0", 1.0, 1.0), ("c", "log1", 0.0, 0.0)]
    variant = [("a", "log0", 1.0, 1.0), ("b", "log0", 1.0, 0.0), ("c", "log1", 0.5, ""), ("d", "log1", 1.0, 1.0)]
    runs = {
        ("raw", 0): FakeRun(tmp_path / "r0.csv", base),
        ("walt", 0): FakeRun(tmp_path / "w0.csv", variant),
        ("walt", 1): FakeRun(tmp_path / "w1.csv", variant),  # no raw run of seed 1: not paired
    }
    mean, lo, hi, seeds = paired_difference(runs, "walt", "v1_pdms", 200, 0)
    assert seeds == 1 and mean == pytest.approx((0.5 + 0.0 + 0.5) / 3)  # d has no raw score: left out
    assert lo <= mean <= hi
    ec = paired_difference(runs, "walt", "v2_ec", 200, 0)
    assert ec[0] == pytest.approx(-1.0)  # only b has EC in both runs
    assert ec[1] == ec[2] == pytest.approx(-1.0)  # one pair: no spread
    assert paired_difference(runs, "raw", "v1_pdms", 200, 0, baseline="walt")[0] == pytest.approx(-1 / 3)
    assert paired_difference(runs, "walt", "v1_pdms", 200, 0, baseline="ae") is None


def test_the_change_of_a_paired_difference_between_two_sweeps_pairs_by_seed_and_scene(tmp_path):
    def sweep(tag, raw, walt, seeds=(0,)):
        return {
            (e, s): FakeRun(tmp_path / f"{tag}{e}{s}.csv", rows)
            for s in seeds
            for e, rows in (("raw", raw), ("walt", walt))
        }

    raw = [("a", "log0", 0.5, ""), ("b", "log0", 1.0, 1.0), ("c", "log1", 0.0, 0.0)]
    walt = [("a", "log0", 1.0, 1.0), ("b", "log0", 1.0, 0.0), ("c", "log1", 0.5, "")]
    strong = sweep("s", raw, walt)  # walt - raw per scene: +0.5, 0, +0.5
    flat = sweep("f", raw, raw)  # walt = raw: no difference
    shifted = sweep("h", [(t, log, p - 0.25, ec) for t, log, p, ec in raw], walt)  # +0.75, +0.25, +0.75

    # against a reference where walt equals raw, the change is the difference itself
    assert difference_of_differences(strong, flat, "walt", "v1_pdms", 200, 0) == paired_difference(
        strong, "walt", "v1_pdms", 200, 0
    )
    # a raw lowered by 0.25 on every scene: the gap grows by exactly 0.25 on every pair, with no spread
    mean, lo, hi, seeds = difference_of_differences(shifted, strong, "walt", "v1_pdms", 200, 0)
    assert (mean, lo, hi, seeds) == (pytest.approx(0.25), pytest.approx(0.25), pytest.approx(0.25), 1)
    # EC: only b has a value in all four runs (-1 - -1 = 0)
    assert difference_of_differences(shifted, strong, "walt", "v2_ec", 200, 0)[:3] == (0.0, 0.0, 0.0)
    # seeds pair only where both sweeps have them
    assert difference_of_differences(sweep("t", raw, walt, seeds=(1,)), strong, "walt", "v1_pdms", 200, 0) is None


def _store_run(tmp_path: Path, experiment: str, seed: int, rows: list[tuple], tag: str = "") -> Path:
    """A run folder with a results.json whose eval entry (with its scenes.csv) lies in a store (``tag``: another
    entry and run folder of the same experiment and seed)."""
    from walt.eval.score import TABLE_COLUMNS
    from walt.stages.store import StageStore

    store = StageStore(tmp_path / "store")

    def make(work: Path) -> None:  # EPDMS: PDMS again
        with open(work / "scenes.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(("token", "log_name", "v1_pdms", "v2_epdms", "v2_ec"))
            w.writerows((t, log, p, p, ec) for t, log, p, ec in rows)

    entry = store.entry("eval", {"run": experiment, "seed": seed} | ({"tag": tag} if tag else {}), {}).ensure(make)
    data = {
        "schema": 1,
        "experiment": experiment,
        "seeds": {"seed": seed, "world": 0, "world_model": 0},
        "stage_hashes": {"eval": entry.hash},
        "pdms": {c: 0.5 for c in TABLE_COLUMNS["v1"]},
        "epdms": {c: 0.5 for c in TABLE_COLUMNS["v2"]},
        "eval": {"split": "test", "scenes": len(rows)},
        "config": {"paths": {"store": str(store.root)}},
    }
    run = tmp_path / "sweep" / f"{experiment}_{seed}{tag}"
    run.mkdir(parents=True)
    (run / "results.json").write_text(json.dumps(data))
    return run


def test_an_archived_sweep_reports_the_same_without_its_store(tmp_path):
    import shutil

    from walt.cli.report import main, report
    from walt.stages.results import read_results

    base = [("a", "log0", 0.5, ""), ("b", "log0", 1.0, 1.0), ("c", "log1", 0.0, 0.0)]
    variant = [("a", "log0", 1.0, 1.0), ("b", "log0", 1.0, 0.0), ("c", "log1", 0.5, "")]
    for seed in (0, 1):
        _store_run(tmp_path, "raw", seed, base)
        _store_run(tmp_path, "walt", seed, variant)
    before = report(tmp_path / "sweep", n_boot=200)
    rows = {(r.experiment, r.seed): r.scene_rows() for r in read_results(tmp_path / "sweep")}
    main([str(tmp_path / "sweep"), "--archive", str(tmp_path / "archive"), "--bootstrap", "200"])
    assert (tmp_path / "archive" / "walt" / "seed1" / "scenes.csv.gz").is_file()
    first = (tmp_path / "archive" / "walt" / "seed1" / "scenes.csv.gz").read_bytes()
    shutil.rmtree(tmp_path / "store")
    shutil.rmtree(tmp_path / "sweep")
    archived = read_results(tmp_path / "archive")
    assert {(r.experiment, r.seed): r.scene_rows() for r in archived} == rows
    assert report(tmp_path / "archive", n_boot=200).split("\n", 1)[1] == before.split("\n", 1)[1]  # title: the root
    again = archived[-1].archive(tmp_path / "again")  # an archived run archives to the same bytes
    assert (again / "scenes.csv.gz").read_bytes() == first


def test_a_rerun_that_reused_every_entry_keeps_the_archived_record_and_other_entries_replace_it(tmp_path):
    """The archived results.json holds what building the entries cost (its stage seconds); a later run of the
    same stage hashes reused them and spent nothing, so it leaves the record alone. Other hashes replace it."""
    from walt.stages.results import read_results

    run = _store_run(tmp_path, "walt", 0, [("a", "log0", 0.5, 0.5)])
    built = json.loads((run / "results.json").read_text()) | {"stage_seconds": {"eval": 46.0}}
    (run / "results.json").write_text(json.dumps(built))
    (record,) = read_results(run)
    folder = record.archive(tmp_path / "archive")
    reused = json.loads((run / "results.json").read_text()) | {"stage_seconds": {"eval": 0.1}}
    (run / "results.json").write_text(json.dumps(reused))
    (rerun,) = read_results(run)
    assert rerun.archive(tmp_path / "archive") == folder
    assert json.loads((folder / "results.json").read_text())["stage_seconds"] == {"eval": 46.0}
    other = _store_run(tmp_path, "walt", 0, [("a", "log0", 1.0, 1.0)], tag="b")  # another eval entry
    (changed,) = read_results(other)
    changed.archive(tmp_path / "archive")
    assert json.loads((folder / "results.json").read_text())["stage_hashes"] == changed["stage_hashes"]
    assert rerun["stage_hashes"] != changed["stage_hashes"]


def test_a_switch_is_paired_with_each_variant_without_it(tmp_path):
    from walt.cli.report import report

    base = [("a", "log0", 0.5, ""), ("b", "log0", 1.0, 1.0), ("c", "log1", 0.0, 0.0)]
    variant = [("a", "log0", 1.0, 1.0), ("b", "log0", 1.0, 0.0), ("c", "log1", 0.5, "")]
    switched = [("a", "log0", 1.0, 1.0), ("b", "log0", 1.0, 1.0), ("c", "log1", 1.0, "")]
    for seed in (0, 1):
        _store_run(tmp_path, "raw", seed, base)
        _store_run(tmp_path, "walt", seed, variant)
        _store_run(tmp_path, "walt_z", seed, switched)
    text = report(tmp_path / "sweep", n_boot=200, switch="_z")
    # walt_z - walt: PDMS (0 + 0 + 0.5) / 3 per seed; EC (0 + 1) / 2, one log; raw has no _z run: no row
    assert "| walt_z | walt | 2 | +16.67 |" in text
    assert "| +50.00 | [+50.00, +50.00] | 0.00 |" in text.split("with the switch")[1]
    assert "| raw_z |" not in text and "| walt | raw | 2 | +33.33 |" in text  # and the table to raw as before
