"""The latent ceiling (walt.analysis.ceiling): kinematic errors with known answers, and round trips
through stand-in tokenizers scored on the tiny world's test split."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from torch import nn

from walt._conf import config_dir
from walt.analysis.ceiling import (
    HUMAN,
    CeilingResult,
    CeilingTargets,
    human_plans,
    kinematic_errors,
    kinematics,
    latent_ceiling,
    round_trip,
)
from walt.eval.split import metric_cache_paths
from walt.models.targets import TrajectoryTarget
from walt.models.tokenizer import TokenizerConfig, TrajectoryTokenizer
from walt.stages.reference import load_references, split_metric_cache


def straight(speed: float = 10.0, n: int = 8) -> np.ndarray:
    """(1, n, 3): straight ahead at ``speed``, waypoints every 0.5 s."""
    x = speed * 0.5 * np.arange(1, n + 1)
    return np.stack([x, np.zeros(n), np.zeros(n)], -1)[None]


class Identity(nn.Module):
    """A 'tokenizer' whose round trip is exact: z_sem is the trajectory itself, z_rec is empty."""

    def encode(self, traj):
        return traj, traj[..., :0]

    def decode(self, z_a):
        return z_a


class Shifted(Identity):
    """A round trip that moves every waypoint ``dx`` metres along x."""

    def __init__(self, dx: float):
        super().__init__()
        self.dx = dx

    def decode(self, z_a):
        return z_a + torch.tensor([self.dx, 0.0, 0.0], dtype=z_a.dtype)


# ------------------------------------------------------------------------ kinematics, by hand


def test_kinematics_start_at_the_current_pose():
    k = kinematics(straight(10.0))
    assert k["speed"].shape == (1, 8) and k["acceleration"].shape == (1, 7) and k["yaw_rate"].shape == (1, 8)
    np.testing.assert_allclose(k["speed"], 10.0)  # the first speed is from (0, 0) to (5, 0) in 0.5 s
    np.testing.assert_allclose(k["acceleration"], 0.0, atol=1e-12)
    poses = straight(10.0)
    poses[0, 0, 0] = 6.0  # the first waypoint 1 m further: 12 m/s from the origin, then 8 m/s
    speed = kinematics(poses)["speed"][0]
    np.testing.assert_allclose(speed[:3], [12.0, 8.0, 10.0])


def test_kinematic_errors_of_a_hand_built_pair():
    target = straight(10.0)
    plan = target.copy()
    plan[0, 3, 0] += 1.0  # waypoint 4 (2 s) 1 m ahead: speeds 10 10 10 12 8 10 10 10
    plan[0, 2, 2] = 0.1  # waypoint 3 turned by 0.1 rad and back: yaw rates 0 0 0.2 -0.2 0 0 0 0
    e = kinematic_errors(plan, target)
    assert e["ade"][0] == pytest.approx(1.0 / 8)
    assert e["fde"][0] == pytest.approx(0.0)
    assert e["speed_rms"][0] == pytest.approx(math.sqrt((2**2 + 2**2) / 8))
    # accelerations (0, 0, 4, -8, 4, 0, 0) m/s^2 against 0
    assert e["acceleration_rms"][0] == pytest.approx(math.sqrt((16 + 64 + 16) / 7))
    assert e["yaw_rate_rms"][0] == pytest.approx(math.sqrt(2 * 0.2**2 / 8))
    zero = kinematic_errors(target, target)
    assert all(float(v[0]) == 0.0 for v in zero.values())


def test_yaw_rate_errors_ignore_full_turns():
    target = straight(5.0)
    target[0, :, 2] = np.linspace(2.9, 3.3, 8)  # heading through +pi
    plan = target.copy()
    plan[0, 4:, 2] -= 2 * np.pi  # the same headings, written in (-pi, pi]
    assert kinematic_errors(plan, target)["yaw_rate_rms"][0] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(kinematics(plan)["yaw_rate"], kinematics(target)["yaw_rate"], atol=1e-12)


def test_shapes_must_match():
    with pytest.raises(ValueError, match="differ in shape"):
        kinematic_errors(straight()[:, :7], straight())


# ------------------------------------------------------------------------ round trips


def test_the_round_trip_is_the_latent_planners_decode_of_the_encoded_target():
    torch.manual_seed(0)
    tok = TrajectoryTokenizer(TokenizerConfig(hidden=16, depth=1, heads=2)).eval()
    target = TrajectoryTarget("latent", tok)  # standardisation mean 0, std 1
    traj = np.random.default_rng(0).normal(size=(5, 8, 3)).astype(np.float32)
    out = round_trip(tok, traj, batch_size=2)
    assert out.dtype == np.float64 and out.shape == (5, 8, 3)
    expected = target.decode(target.encode(torch.from_numpy(traj))).numpy()
    np.testing.assert_allclose(out, expected, atol=1e-5)
    np.testing.assert_array_equal(round_trip(Identity(), traj.astype(np.float64)), traj)


@pytest.fixture(scope="module")
def eval_inputs(pipeline):
    """The tiny world's test split: metric-cache paths and PDM-Closed references."""
    root, _ = pipeline
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose("train", overrides=[f"paths.root={Path(root) / 'walt-outputs'}", "scale=tiny"])
    return metric_cache_paths(split_metric_cache(cfg)), load_references(cfg)


def test_an_exact_round_trip_scores_as_the_human_with_zero_errors(eval_inputs):
    paths, refs = eval_inputs
    results = latent_ceiling({"identity": Identity()}, paths, refs)
    assert list(results) == [HUMAN, "identity"]
    human, ident = results[HUMAN], results["identity"]
    assert human.summary["scenes"] == len(paths) and human.summary["v2_ec_scenes"] > 0
    assert len(ident.rows) == len(human.rows)
    for a, b in zip(ident.rows, human.rows, strict=True):
        assert a.keys() == b.keys()
        for k in a:
            same = a[k] == b[k] or (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k]))
            assert same, (a["token"], k, a[k], b[k])
    assert all(np.all(v == 0.0) for v in ident.errors.values())
    assert ident.summary["ec_lost"] == 0.0 and ident.summary["ec_gained"] == 0.0
    assert human.summary["v1_nc"] > 0.99  # the logged human, as the eval stage's human baseline


def test_a_lossy_round_trip_is_scored_and_measured(eval_inputs):
    paths, refs = eval_inputs
    shifted = latent_ceiling({"shifted": Shifted(3.0)}, paths, refs, include_human=False)["shifted"]
    np.testing.assert_allclose(shifted.errors["ade"], 3.0)  # every waypoint 3 m off
    np.testing.assert_allclose(shifted.errors["fde"], 3.0)
    human = human_plans(paths)
    tokens = sorted(human)
    target = np.stack([human[t] for t in tokens])
    expected = kinematic_errors(target + np.array([3.0, 0.0, 0.0]), target)
    for k, v in expected.items():
        np.testing.assert_allclose(shifted.errors[k], v, atol=1e-12)
    assert [r["token"] for r in shifted.rows] == tokens
    assert "ec_lost" not in shifted.summary  # nothing to compare with without the human's row
    # a 3 m jump of the first waypoint is a 6 m/s speed error in the first frame
    assert np.all(shifted.errors["speed_rms"] > 0.5)
    with pytest.raises(ValueError, match="human"):
        latent_ceiling({HUMAN: Identity()}, paths, refs)


def test_the_targets_hold_for_an_exact_round_trip_and_fail_by_the_margins(eval_inputs):
    paths, refs = eval_inputs
    results = latent_ceiling({"identity": Identity(), "shifted": Shifted(3.0)}, paths, refs)
    human, targets = results[HUMAN], CeilingTargets()
    assert targets.check(results["identity"], human) == {"pdms": True, "ec": True, "ade": True}
    assert targets.check(results["shifted"], human)["ade"] is False  # 3 m > 0.05 m
    # at the margins: a PDMS exactly 0.5 points under the human's meets it, a hair more does not
    at = CeilingResult("at", [], dict(human.summary, v1_pdms=human.summary["v1_pdms"] - 0.005), {"ade": np.zeros(1)})
    assert targets.check(at, human)["pdms"] is True
    at.summary["v1_pdms"] -= 1e-6
    assert targets.check(at, human)["pdms"] is False
    at.summary["v2_ec"] = human.summary["v2_ec"] - 0.051
    assert targets.check(at, human)["ec"] is False


def test_the_script_pools_an_experiments_seeds_in_its_targets_row(eval_inputs):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments" / "diagnostics"))
    import latent_ceiling as script

    paths, refs = eval_inputs
    tokenizers = {"ae seed 0": Identity(), "ae seed 1": Shifted(3.0), "ae tokenizer.model.hidden=256": Identity()}
    results = latent_ceiling(tokenizers, paths, refs)
    assert script.group_of("ae seed 1") == "ae" and script.group_of("ae tokenizer.model.hidden=256 seed 2") == (
        "ae tokenizer.model.hidden=256"
    )
    rows = {line.split(" | ")[0].lstrip("| "): line for line in script.target_table(results, CeilingTargets())[2:]}
    assert set(rows) == {"ae", "ae tokenizer.model.hidden=256"}
    cells = rows["ae"].strip("| ").split(" | ")
    met = [CeilingTargets().check(results[k], results[HUMAN]) for k in ("ae seed 0", "ae seed 1")]
    assert cells[1] == "2" and cells[4] == "1.500 [0.000, 3.000]"  # ADE: 0 and 3 m
    assert cells[5:] == [f"{sum(m[k] for m in met)}/2" for k in ("pdms", "ec", "ade")] and cells[7] == "1/2"


class Split(nn.Module):
    """z_sem carries the xy of each waypoint, z_rec its heading; the decoder puts them back side by side."""

    def encode(self, traj):
        return traj[..., :2], traj[..., 2:]

    def decode(self, z_a):
        return z_a


def test_a_round_trip_of_one_branch_zeroes_the_other():
    traj = np.random.default_rng(1).normal(size=(4, 8, 3))
    np.testing.assert_array_equal(round_trip(Split(), traj), traj)
    rec, sem = round_trip(Split(), traj, branches="rec"), round_trip(Split(), traj, branches="sem")
    np.testing.assert_array_equal(rec[..., :2], 0.0)  # z_sem zeroed: the xy are gone, the heading stays
    np.testing.assert_array_equal(rec[..., 2], traj[..., 2])
    np.testing.assert_array_equal(sem[..., :2], traj[..., :2])
    np.testing.assert_array_equal(sem[..., 2], 0.0)
    with pytest.raises(ValueError, match="branches"):
        round_trip(Split(), traj, branches="z_rec")
