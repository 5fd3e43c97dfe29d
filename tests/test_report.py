"""walt-report's paired differences on hand-made per-scene scores."""

from __future__ import annotations

import csv
from pathlib import Path
from types import SimpleNamespace

import pytest

from walt.cli.report import paired_difference

FIELDS = ("token", "log_name", "v1_pdms", "v2_ec")


class FakeRun:
    def __init__(self, path: Path, rows: list[tuple]):
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(FIELDS)
            w.writerows(rows)
        self.scenes = path

    def entry(self, stage: str):
        return SimpleNamespace(scenes=self.scenes)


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
