"""walt's PDM score against the numbers navsim's own, unmodified code produced on the same inputs.

The inputs (seeded plans; 120 embedded-world scenes with 8 proposals each; extended-comfort pairs)
and navsim's outputs are committed in experiments/results/pdm_exactness/ (README there: navsim
commits, stand-ins, how they were made). walt's side runs here through
experiments/pdm_exactness/harness.py; neither navsim nor the world is needed.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

HARNESS = Path(__file__).resolve().parents[1] / "experiments" / "pdm_exactness" / "harness.py"
PIPELINE_SLOTS = (1, 2, 3)  # the human, constant velocity and the first perturbation of each scene


def _harness():
    spec = importlib.util.spec_from_file_location("pdm_exactness_harness", HARNESS)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


h = _harness()
CASES = [(v, k) for v, cols in h.METRICS.items() for k in cols]


@pytest.fixture(scope="module")
def inputs() -> dict:
    return h.load(h.INPUTS)


@pytest.fixture(scope="module")
def navsim() -> dict:
    return h.load(h.NAVSIM)


@pytest.fixture(scope="module")
def walt(inputs) -> dict:
    return h.walt_results(inputs, pipeline=False)


@pytest.fixture(scope="module")
def pipeline(inputs) -> tuple[np.ndarray, dict]:
    """walt's ``score_scenes`` on a subset of the proposals (the full set: ``harness.py``)."""
    chosen = np.isin(h.proposal_slot(inputs), PIPELINE_SLOTS)
    return chosen, h.pipeline_metrics(inputs, h.walt_scenes(inputs), chosen)


def _compare(a: np.ndarray, b: np.ndarray, tol: float, what: str) -> None:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    assert a.shape == b.shape, what
    bad = np.flatnonzero(~(np.abs(a - b) <= tol).reshape(len(a), -1).all(-1))
    assert not len(bad), (
        f"{what}: {len(bad)} of {len(a)} differ, e.g. #{bad[:5]}: walt {a[bad[:3]]} navsim {b[bad[:3]]}"
    )


@pytest.mark.parametrize("key", ["plan_states", "prop_states"])
def test_simulated_states_match_navsims_simulator(walt, navsim, key):
    _compare(walt[key], navsim[key], 1e-9, key)


@pytest.mark.parametrize("key", ["plan_comfort_v1", "plan_comfort_v2", "prop_comfort_v1", "prop_comfort_v2"])
def test_comfort_checks_match_navsim(walt, navsim, key):
    _compare(walt[key], navsim[key], 0.0, key)


def test_extended_comfort_matches_navsim(walt, navsim):
    _compare(walt["ec"], navsim["ec"], 0.0, "ec")


@pytest.mark.parametrize(("version", "metric"), CASES)
def test_every_sub_metric_of_every_proposal_matches_navsims_scorer(walt, navsim, version, metric):
    key = f"batch_{version}_{metric}"
    _compare(walt[key], navsim[key], 1e-9 if metric == "ep" else 0.0, key)


@pytest.mark.parametrize(("version", "metric"), [*CASES, ("v1", "pdms")])
def test_scoring_against_the_reference_with_the_human_filter_matches_pdm_score(pipeline, navsim, version, metric):
    chosen, walt = pipeline
    key = f"{version}_{metric}"
    tol = 1e-9 if metric in ("ep", "pdms") else 0.0
    _compare(walt[key][chosen], navsim[f"pipe_{key}"][chosen], tol, f"pipe_{key}")


@pytest.mark.parametrize(("version", "metric"), CASES)
def test_the_inputs_exercise_every_sub_metric(navsim, version, metric):
    values = navsim[f"batch_{version}_{metric}"]
    if metric == "ep":
        assert (values < 1).sum() > 10 and (values == 1).sum() > 10
    else:
        assert len(np.unique(values)) > 1 and min(np.unique(values, return_counts=True)[1]) >= 3
