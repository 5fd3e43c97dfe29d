"""PDMS (NAVSIM v1.1) and EPDMS (NAVSIM v2.2, one-stage) of plans on their scenes.

``score_scenes`` simulates every plan (and each scene's PDM-Closed reference, and for the v2 human
filter the logged human trajectory) in one batch, scores the proposals of each scene with the
sub-metrics of ``walt.eval.metrics``, normalises ego progress against the reference, applies the
human filter (v2), pairs adjacent scenes of a log for the two-frame extended comfort (v2) and
returns one row per scene with every sub-metric, like navsim's per-scene CSV.

    PDMS  = NC * DAC * (5 TTC + 5 EP + 2 C) / 12
    EPDMS = NC * DAC * DDC * TLC * (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16   (EC undefined: / 14)
"""

from __future__ import annotations

import math

import numpy as np
import shapely

from walt.eval import metrics as m
from walt.eval.comfort import comfort, extended_comfort
from walt.eval.scene import ScoringError, ScoringScene
from walt.eval.simulate import DT, footprint, sample_reference, simulate, simulate_plans

SEMANTICS = {"v1": "navsim v1.1 PDMS", "v2": "navsim v2.2 EPDMS (one-stage, log replay, human filter)"}
V1_COLUMNS = ("nc", "dac", "ddc", "ep", "ttc", "c", "pdms")
V2_COLUMNS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec", "epdms")
TABLE_COLUMNS = {  # the paper's tables: Table 3 (v1.1; DDC is not a v1.1 column there) and Table 2 (v2.2)
    "v1": tuple(c for c in V1_COLUMNS if c != "ddc"),
    "v2": V2_COLUMNS,
}
FILTERED = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc")  # the human filter's columns (never EC)
EC_MAX_GAP_S = 0.55


def kept_objects(scene: ScoringScene, version: str) -> np.ndarray:
    """v2's log-replay policy drops every object overlapping the ego at t = 0; v1 keeps all."""
    keep = np.ones(len(scene.object_tokens), dtype=bool)
    if version == "v2" and len(keep):
        corners = footprint(np.r_[scene.ego_state, np.zeros(4)][None])[0, :4]
        ego = shapely.Polygon(corners)
        polys = scene.object_polygons[0]
        present = np.array([p is not None for p in polys], dtype=bool)
        keep[present] = ~shapely.intersects(ego, polys[present])
    return keep


def score_proposals(
    scene: ScoringScene, states: np.ndarray, version: str, history: bool = True, comfort_checks: dict | None = None
) -> dict:
    """Sub-metrics (P,) of P proposals (P, 41, 11) simulated in ``scene``; progress normalised over them.

    ``comfort_checks`` may carry the comfort sub-metrics already computed for these states (``"c"`` for
    v1, ``"hc"`` for v2, each (P,)), as :func:`score_scenes` does for all scenes in one batch.
    """
    comfort_checks = comfort_checks or {}
    scene = scene.for_version(version)  # v2 observes the objects of t = 0 ... 4 s only, as navsim v2
    area = m.ego_area(scene, states)
    keep = kept_objects(scene, version)
    out = {
        "nc": m.no_at_fault_collisions(scene, states, area, keep),
        "dac": m.drivable_area_compliance(area),
        "ddc": m.driving_direction_compliance(area, version),
        "ttc": m.time_to_collision(scene, states, area, keep, version),
        "progress": m.raw_progress(scene, area),
    }
    if version == "v1":
        out["c"] = comfort_checks["c"] if "c" in comfort_checks else comfort(states, "v1").all(-1).astype(np.float64)
        multiplier = out["nc"] * out["dac"]
    else:
        out["tlc"] = m.traffic_light_compliance(scene, area)
        out["lk"] = m.lane_keeping(scene, area)
        if not history:
            out["hc"] = np.ones(len(states))
        else:
            out["hc"] = comfort_checks["hc"] if "hc" in comfort_checks else m.history_comfort(scene, states)
        multiplier = out["nc"] * out["dac"] * out["ddc"] * out["tlc"]
    best = float(np.max(out["progress"] * multiplier))
    if best > m.PROGRESS_THRESHOLD:
        ep = out["progress"] * multiplier / best if version == "v1" else np.clip(out["progress"] / best, 0.0, 1.0)
    else:
        ep = np.ones(len(states))
        if version == "v1":
            ep[multiplier == 0.0] = 0.0
    out["ep"] = ep
    return out


def pdms(row: dict) -> float:
    return row["nc"] * row["dac"] * (5 * row["ttc"] + 5 * row["ep"] + 2 * row["c"]) / 12


def epdms(row: dict) -> float:
    weighted, total = 5 * row["ep"] + 5 * row["ttc"] + 2 * row["lk"] + 2 * row["hc"], 14
    if not math.isnan(row["ec"]):  # EC undefined (no previous scene): its weight is dropped
        weighted, total = weighted + 2 * row["ec"], 16
    return row["nc"] * row["dac"] * row["ddc"] * row["tlc"] * weighted / total


def previous_scene(rows: list[dict]) -> list[int | None]:
    """For each scene row, the index of the row of the same log that started 0 < dt <= 0.55 s before it."""
    out: list[int | None] = [None] * len(rows)
    by_log: dict[str, list[int]] = {}
    for i, r in enumerate(rows):
        by_log.setdefault(r["log_name"], []).append(i)
    for idx in by_log.values():
        idx.sort(key=lambda i: rows[i]["timestamp_us"])
        for a, b in zip(idx, idx[1:], strict=False):
            dt = (rows[b]["timestamp_us"] - rows[a]["timestamp_us"]) / 1e6
            if 0 < dt <= EC_MAX_GAP_S:
                out[b] = a
    return out


def score_scenes(
    scenes: list[ScoringScene], plans: np.ndarray, versions=("v1", "v2"), human_filter: bool = True
) -> tuple[list[dict], np.ndarray]:
    """Per-scene rows (``token``, ``log_name``, ``timestamp_us``, ``v1_*`` / ``v2_*`` sub-metrics) and the
    plans' simulated states (B, 41, 11); EC and EPDMS need neighbouring scenes: :func:`add_extended_comfort`.

    ``plans`` (B, 8, 3) local rear-axle poses at 0.5 ... 4 s. Every scene needs its PDM-Closed
    reference (the ``reference`` stage); a scene without one is an error, not a silent zero.
    """
    plans = np.asarray(plans, dtype=np.float64)
    if plans.shape != (len(scenes), 8, 3) or not np.isfinite(plans).all():
        bad = [s.token for s, p in zip(scenes, plans, strict=False) if not np.isfinite(p).all()][:3]
        raise ScoringError(f"need finite plans (B={len(scenes)}, 8, 3); got {plans.shape}; non-finite: {bad}")
    missing = [s.token for s in scenes if s.reference is None]
    if missing:
        raise ScoringError(
            f"{len(missing)} scene(s) have no PDM-Closed reference (e.g. {missing[:3]}): run walt-train stage=reference"
        )
    initial = np.stack([s.ego_state for s in scenes])
    # the scenes' start times: navsim stamps and samples plans and the reference in float seconds
    # from them, truncated to microseconds (``simulate.interpolate_plan``, ``sample_reference``)
    start = np.array([s.timestamp_us for s in scenes], dtype=np.int64)
    agent = simulate_plans(initial, plans, start_us=start)
    reference = simulate(initial, sample_reference(np.stack([s.reference for s in scenes]), start))
    human = None
    if "v2" in versions:
        human = simulate_plans(initial, np.stack([s.human_trajectory for s in scenes]), start_us=start)
    both = np.stack([reference, agent], 1)  # (S, 2, 41, 11): the reference normalises progress
    c = comfort(both.reshape(-1, *both.shape[2:]), "v1").all(-1).reshape(len(scenes), 2) if "v1" in versions else None
    hc = m.history_comfort_batch(scenes, both) if "v2" in versions else None
    rows = []
    for i, scene in enumerate(scenes):
        row: dict = {"token": scene.token, "log_name": scene.log_name, "timestamp_us": scene.timestamp_us}
        if "v1" in versions:
            checks = {"c": c[i].astype(np.float64)}
            sub = {k: float(v[1]) for k, v in score_proposals(scene, both[i], "v1", comfort_checks=checks).items()}
            row |= {f"v1_{k}": sub[k] for k in V1_COLUMNS[:-1]}
            row["v1_pdms"] = pdms(sub)
        if "v2" in versions:
            checks = {"hc": hc[i]}
            sub = {k: float(v[1]) for k, v in score_proposals(scene, both[i], "v2", comfort_checks=checks).items()}
            if human_filter:
                ref = score_proposals(scene, human[i : i + 1], "v2", history=False)
                for k in FILTERED:
                    if float(ref[k][0]) == 0.0:
                        sub[k] = 1.0
            row |= {f"v2_{k}": sub[k] for k in V2_COLUMNS[:-2]}
        rows.append(row)
    return rows, agent


def add_extended_comfort(rows: list[dict], states: np.ndarray) -> list[dict]:
    """Fill ``v2_ec`` (two-frame comfort against the previous scene of the log; NaN without one) and
    ``v2_epdms`` in every row; ``states`` (B, 41, 11) are the rows' simulated plans."""
    for i, j in enumerate(previous_scene(rows)):
        ec = float("nan")
        if j is not None:
            shift = round((rows[i]["timestamp_us"] - rows[j]["timestamp_us"]) / 1e6 / DT)
            ec = float(extended_comfort(states[i : i + 1, :-shift], states[j : j + 1, shift:])[0])
        rows[i]["v2_ec"] = ec
        rows[i]["v2_epdms"] = epdms({k: rows[i][f"v2_{k}"] for k in V2_COLUMNS[:-1]})
    return rows


def score(scenes: list[ScoringScene], plans: np.ndarray, versions=("v1", "v2"), human_filter: bool = True):
    """:func:`score_scenes` then (v2) :func:`add_extended_comfort`: complete rows for a set of scenes."""
    rows, states = score_scenes(scenes, plans, versions, human_filter)
    return add_extended_comfort(rows, states) if "v2" in versions else rows


def summarize(rows: list[dict], versions=("v1", "v2")) -> dict:
    """Means over scenes of every sub-metric and score (EC over the scenes where it is defined)."""
    out: dict = {"scenes": len(rows)}
    for v, cols in (("v1", V1_COLUMNS), ("v2", V2_COLUMNS)):
        if v not in versions:
            continue
        for c in cols:
            values = np.array([r[f"{v}_{c}"] for r in rows], dtype=np.float64)
            defined = ~np.isnan(values)
            if c != "ec" and not defined.all():
                raise ScoringError(f"{int((~defined).sum())} scene(s) have an undefined {v} {c}")
            out[f"{v}_{c}"] = float(values[defined].mean()) if defined.any() else float("nan")
        if v == "v2":
            out["v2_ec_scenes"] = int(sum(not math.isnan(r["v2_ec"]) for r in rows))
    return out
