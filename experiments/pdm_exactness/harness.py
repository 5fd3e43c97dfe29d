"""walt's side of the navsim differential harness: walt's scorer on the harness inputs, against navsim.

    python experiments/pdm_exactness/harness.py      # writes experiments/results/pdm_exactness_harness.md

Reads ``experiments/results/pdm_exactness/inputs.npz`` (``make_inputs.py``) and ``navsim_outputs.npz``
(numbers from navsim's own code, README in that folder), rebuilds each scene as a walt metric-cache
dict, and runs walt's public scoring functions: ``simulate`` / ``simulate_plans``, ``comfort``,
``extended_comfort``, ``score_proposals`` (every proposal of a scene in one batch, as navsim's
``PDMScorer.score_proposals``) and ``score_scenes`` (the evaluation of one plan against the PDM-Closed
reference with the human filter, as navsim's ``pdm_score``). ``tests/test_pdm_exactness.py`` asserts
the agreement; this script prints and writes the table of largest differences.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from walt.eval.comfort import comfort, extended_comfort
from walt.eval.scene import LAYERS, ScoringScene
from walt.eval.score import score_proposals, score_scenes
from walt.eval.simulate import sample_reference, simulate, simulate_plans

RESULTS = Path(__file__).resolve().parents[1] / "results"
INPUTS = RESULTS / "pdm_exactness" / "inputs.npz"
NAVSIM = RESULTS / "pdm_exactness" / "navsim_outputs.npz"
TABLE = RESULTS / "pdm_exactness_harness.md"
METRICS = {"v1": ("nc", "dac", "ddc", "ep", "ttc", "c"), "v2": ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc")}
EC_SHIFT = 5  # consecutive scenes are 0.5 s apart


def load(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as f:
        return dict(f)


def _ragged(z: dict, key: str, i: int) -> np.ndarray:
    start = z[key + "_start"]
    return z[key][start[i] : start[i + 1]]


def walt_cache(z: dict, s: int, sighted: bool = True) -> dict:
    """Scene ``s`` of the inputs as the metric-cache dict walt's world stage writes, plus (``sighted``)
    the 2 Hz frames each object was annotated at, which that stage does not store yet (README)."""
    drivable = {layer: {"ids": [], "polygons": []} for layer in LAYERS}
    light_rings = {}
    for r in np.flatnonzero(z["ring_scene"] == s):
        layer, rid, ring = str(z["ring_layer"][r]), str(z["ring_id"][r]), _ragged(z, "ring_xy", r)
        if layer == "LIGHT":
            light_rings[rid] = ring
        else:
            drivable[layer]["ids"].append(rid)
            drivable[layer]["polygons"].append(ring)
    lights = np.flatnonzero(z["light_scene"] == s)
    objs = np.flatnonzero(z["obj_scene"] == s)
    cache = {
        "format": "walt-metric-cache",
        "version": 1,
        "token": str(z["scene_token"][s]),
        "log_name": str(z["scene_log"][s]),
        "map_name": str(z["scene_map"][s]),
        "timestamp_us": int(z["scene_timestamp_us"][s]),
        "ego_state": z["ego_state"][s],
        "human_trajectory": z["human"][s],
        "past_human_trajectory": {"states": z["past_states"][s], "times_s": z["past_times"][s]},
        "observation": {
            "tokens": z["obj_token"][objs],
            "types": z["obj_type"][objs],
            "sizes": z["obj_size"][objs].reshape(-1, 3),
            "first_velocity": z["obj_first_velocity"][objs].reshape(-1, 2),
            "first_heading": z["obj_first_heading"][objs],
            "times_s": np.round(np.arange(51) * 0.1, 6),
            "poses": z["obj_poses"][objs].reshape(-1, 51, 3).transpose(1, 0, 2),
            "velocities": z["obj_velocities"][objs].reshape(-1, 51, 2).transpose(1, 0, 2),
        },
        "drivable_map": {k: v for k, v in drivable.items() if v["ids"]},
        "route_lane_ids": [str(r) for r in _ragged(z, "route", s)],
        "centerline": _ragged(z, "centerline", s),
        "traffic_lights": {
            "ids": z["light_id"][lights],
            "polygons": [light_rings[str(i)] for i in z["light_id"][lights]],
            "on_route": z["light_on_route"][lights],
            "is_red": z["light_red"][lights].reshape(-1, 9).T,
            "is_red_10hz": z["light_red_10hz"][lights].reshape(-1, 41).T,
        },
        "pdm_closed": {"poses": z["reference"][s]},
    }
    if sighted:
        cache["observation"]["sighted"] = z["obj_sighted"][objs].reshape(-1, 11).T
    return cache


def walt_scenes(z: dict, sighted: bool = True) -> list[ScoringScene]:
    return [ScoringScene.from_cache(walt_cache(z, s, sighted)) for s in range(len(z["scene_token"]))]


def proposal_states(z: dict, timed: bool = True) -> np.ndarray:
    """Simulated states (P, 41, 11) of every proposal: the reference from its 10 Hz poses, plans from 8 poses;
    ``timed``: with the scenes' start times (navsim's time arithmetic), else at exact relative times."""
    initial = z["ego_state"][z["prop_scene"]]
    start = z["scene_timestamp_us"][z["prop_scene"]] if timed else np.full(len(initial), None)
    is_ref = z["prop_kind"] == "reference"
    out = np.zeros((len(initial), 41, 11))
    ref = z["reference"][z["prop_scene"][is_ref]]
    out[is_ref] = simulate(initial[is_ref], sample_reference(ref, start[is_ref] if timed else None))
    out[~is_ref] = simulate_plans(initial[~is_ref], z["prop_plan"][~is_ref], start_us=start[~is_ref] if timed else None)
    return out


def batch_metrics(z: dict, scenes: list[ScoringScene], states: np.ndarray, version: str) -> dict[str, np.ndarray]:
    """Sub-metrics (P,) of every proposal, each scene's proposals scored together."""
    out = {k: np.full(len(states), np.nan) for k in METRICS[version]}
    for s, scene in enumerate(scenes):
        props = np.flatnonzero(z["prop_scene"] == s)
        sub = score_proposals(scene, states[props], version)
        for k in out:
            out[k][props] = sub[k]
    return out


def proposal_slot(z: dict) -> np.ndarray:
    """(P,) each proposal's index in its scene: 0 reference, 1 human, 2 constant velocity, 3 ... perturbations."""
    scene = z["prop_scene"]
    first = np.searchsorted(scene, scene)  # proposals are stored scene by scene
    return np.arange(len(scene)) - first


def pipeline_metrics(z: dict, scenes: list[ScoringScene], chosen: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """``score_scenes`` rows of the (``chosen``) non-reference proposals: each against the scene's
    reference, human filter on; NaN elsewhere."""
    keep = z["prop_kind"] != "reference"
    props = np.flatnonzero(keep if chosen is None else keep & chosen)
    rows, _ = score_scenes([scenes[s] for s in z["prop_scene"][props]], z["prop_plan"][props])
    out = {}
    for v, cols in METRICS.items():
        for k in (*cols, "pdms") if v == "v1" else cols:
            out[f"{v}_{k}"] = np.full(len(z["prop_scene"]), np.nan)
            out[f"{v}_{k}"][props] = [r[f"{v}_{k}"] for r in rows]
    return out


def extended_comfort_pairs(z: dict, states: np.ndarray) -> np.ndarray:
    cur, prev = states[z["pair_current"]], states[z["pair_previous"]]
    return extended_comfort(cur[:, :-EC_SHIFT], prev[:, EC_SHIFT:]).astype(np.float64)


def walt_results(z: dict, pipeline: bool = True) -> dict[str, np.ndarray]:
    """Every number the harness compares, computed by walt."""
    scenes = walt_scenes(z)
    states = proposal_states(z)
    plans = simulate_plans(z["plan_initial"], z["plan_poses"], start_us=z["plan_timestamp_us"])
    out = {"plan_states": plans, "prop_states": states, "ec": extended_comfort_pairs(z, states)}
    for v in METRICS:
        out[f"plan_comfort_{v}"] = comfort(plans, v)
        out[f"prop_comfort_{v}"] = comfort(states, v)
        out |= {f"batch_{v}_{k}": a for k, a in batch_metrics(z, scenes, states, v).items()}
    if pipeline:
        out |= {f"pipe_{k}": a for k, a in pipeline_metrics(z, scenes).items()}
    return out


def differences(walt: dict, navsim: dict) -> list[tuple[str, int, float]]:
    """(what, compared values, largest |walt - navsim|) for every key both sides have (NaN = not compared)."""
    rows = []
    for key in sorted(set(walt) & set(navsim)):
        a, b = np.asarray(walt[key], dtype=np.float64), np.asarray(navsim[key], dtype=np.float64)
        both = ~np.isnan(b)
        if np.isnan(a[both]).any():
            raise ValueError(f"{key}: walt has no value where navsim has one")
        n = int(both.sum()) if a.ndim == 1 else int(both.reshape(len(b), -1).all(-1).sum())
        rows.append((key, n, float(np.abs(a[both] - b[both]).max()) if both.any() else 0.0))
    return rows


def value_counts(navsim: dict) -> dict[str, dict[str, int]]:
    """How often navsim gave each value of each batch sub-metric (EP: 0, in between, 1)."""
    out = {}
    for v, cols in METRICS.items():
        for k in cols:
            values = navsim[f"batch_{v}_{k}"]
            labels = np.where(values == 0, "0", np.where(values == 1, "1", "0 < x < 1")) if k == "ep" else values
            out[f"{v}_{k}"] = {f"{u:g}" if k != "ep" else u: int((labels == u).sum()) for u in np.unique(labels)}
    return out


def mismatches(walt: dict, navsim: dict, prefix: str = "batch_") -> dict[str, int]:
    """Per batch sub-metric: proposals where walt and ``navsim[prefix + ...]`` disagree (EP beyond 1e-9)."""
    out = {}
    for v, cols in METRICS.items():
        for k in cols:
            a, b = walt[f"batch_{v}_{k}"], navsim[f"{prefix}{v}_{k}"]
            out[f"{v}_{k}"] = int((np.abs(a - b) > (1e-9 if k == "ep" else 0.0)).sum())
    return out


def extra_sections(z: dict, walt: dict, navsim: dict) -> list[str]:
    """walt without the scenes' start times, the cache without ``sighted``, and navsim's wall time per scene."""
    scenes = walt_scenes(z)
    untimed = proposal_states(z, timed=False)
    plans = simulate_plans(z["plan_initial"], z["plan_poses"])
    untimed_batch = {f"batch_{v}_{k}": a for v in METRICS for k, a in batch_metrics(z, scenes, untimed, v).items()}
    moved = mismatches(untimed_batch, navsim)
    ep = max(float(np.abs(untimed_batch[f"batch_{v}_ep"] - navsim[f"batch_{v}_ep"]).max()) for v in METRICS)
    no_sighted = mismatches(
        {
            f"batch_{v}_{k}": a
            for v in METRICS
            for k, a in batch_metrics(z, walt_scenes(z, sighted=False), walt["prop_states"], v).items()
        },
        navsim,
    )
    states_diff = np.abs(untimed - navsim["prop_states"]).max(axis=(1, 2))
    lines = [
        "",
        "## walt without the scenes' start times",
        "",
        "Without a start time walt samples plans and the reference at exact relative times; navsim stamps them in",
        "float seconds from the scene's start and truncates to microseconds (README). Run that way on these inputs,",
        f"walt's proposal states differ from navsim's by up to {states_diff.max():.3g} "
        f"({int((states_diff > 1e-9).sum())} of {len(states_diff)} proposals beyond 1e-9; plans: up to "
        f"{np.abs(plans - navsim['plan_states']).max():.3g}), EP by up to {ep:.3g}; sub-metrics that then differ "
        "(batch, proposals): " + ", ".join(f"{k} {n}" for k, n in moved.items()) + ".",
        "",
        "## walt's metric cache without the annotated frames",
        "",
        "Proposals where walt differs from navsim when the cache has no `observation.sighted` (what walt's world stage",
        "writes today): " + ", ".join(f"{k} {n}" for k, n in no_sighted.items()) + ".",
        "",
        "## navsim's wall time per scene (single thread)",
        "",
        "| | v1.1 | v2 |",
        "|---|---:|---:|",
    ]
    for what, key in (
        ("`pdm_score` (human plan)", "pipeline"),
        ("`PDMScorer.score_proposals` ({PDM-Closed, human})", "scorer"),
    ):
        v1, v2 = (1e3 * np.median(navsim[f"time_{v}_{key}_s"]) for v in ("v1", "v2"))
        lines.append(f"| {what}, median ms | {v1:.1f} | {v2:.1f} |")
    return lines


def table(rows: list[tuple[str, int, float]], counts: dict) -> str:
    lines = [
        "# walt vs navsim: PDM score differential harness",
        "",
        "Inputs: `python experiments/pdm_exactness/make_inputs.py --world <store>/world/<hash>` (world and",
        "navsim run as in `experiments/results/pdm_exactness/README.md`); table: "
        "`python experiments/pdm_exactness/harness.py`;",
        "check: `python -m pytest -q tests/test_pdm_exactness.py`.",
        "",
        "`batch_*`: every proposal of a scene scored together (navsim `PDMScorer.score_proposals`, walt",
        "`score_proposals`); `pipe_*`: one proposal against the PDM-Closed reference with the human filter (navsim",
        "`pdm_score`, walt `score_scenes`); states: simulated (41, 11) per plan; comfort: the six checks.",
        "",
        "| what | compared | max abs(walt - navsim) |",
        "|---|---:|---:|",
    ]
    lines += [f"| {k} | {n} | {d:.3g} |" for k, n, d in rows]
    lines += ["", "Values navsim gave per sub-metric (batch, 960 proposals):", ""]
    lines += ["| metric | value: count |", "|---|---|"]
    lines += [f"| {k} | {', '.join(f'{u}: {c}' for u, c in v.items())} |" for k, v in counts.items()]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=TABLE)
    args = parser.parse_args()
    navsim, z = load(NAVSIM), load(INPUTS)
    walt = walt_results(z)
    text = table(differences(walt, navsim), value_counts(navsim)) + "\n".join(extra_sections(z, walt, navsim)) + "\n"
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
