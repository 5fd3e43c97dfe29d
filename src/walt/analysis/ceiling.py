"""The latent ceiling: what a tokenizer's latent interface allows a perfect planner to score.

A latent planner can do no better than decoding the latents of the logged (human) future. So the
ground-truth trajectories of a split are encoded (without semantic masking, as the planner's latent
target does) and decoded again, and those round-trip plans are scored with the eval stage's own
scorer (``walt.eval.split.score_split``: PDMS v1.1, EPDMS v2 and its sub-scores, EC included). The
human's trajectories are scored in the same way, the ceiling of the ceiling.

Extended comfort (EC) compares a plan with the previous scene's plan of the same log, so it reacts
to per-frame errors of the round trip that barely move the waypoints: :func:`kinematic_errors` gives
the speed, acceleration and yaw-rate errors of a plan against its target, finite differences of the
poses at 0.5 s with the current pose (0, 0, 0) as the first point, RMS over the waypoints, and the
ADE / FDE of the round trip.

Nothing here needs Lightning: ``tokenizer`` is any object with ``encode(traj) -> (z_sem, z_rec)`` and
``decode(z_a) -> traj`` on (B, P, 3) tensors (``walt.models.tokenizer.TrajectoryTokenizer``, loaded
with ``load_tokenizer``, which also puts it in eval mode).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from walt.eval.score import summarize
from walt.eval.split import read_scene, score_split

DT_S = 0.5  # the plans' waypoint spacing
VERSIONS = ("v1", "v2")
HUMAN = "human"
ERROR_KEYS = ("ade", "fde", "speed_rms", "acceleration_rms", "yaw_rate_rms")


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles into [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def _with_origin(poses: np.ndarray) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[-1] != 3:
        raise ValueError(f"expected poses (B, P, 3); got {poses.shape}")
    return np.concatenate([np.zeros((len(poses), 1, 3)), poses], axis=1)  # (B, P + 1, 3)


def kinematics(poses: np.ndarray, dt: float = DT_S) -> dict[str, np.ndarray]:
    """Per-frame speed (B, P) in m/s, acceleration (B, P - 1) in m/s^2 and yaw rate (B, P) in rad/s of
    local poses (B, P, 3), by finite differences from the current pose (0, 0, 0) onwards.

    speed_k = |xy_k - xy_(k-1)| / dt, acceleration_k = (speed_(k+1) - speed_k) / dt, yaw rate_k =
    wrap(yaw_k - yaw_(k-1)) / dt, for k = 1 ... P with pose 0 the origin.
    """
    step = np.diff(_with_origin(poses), axis=1)  # (B, P, 3)
    speed = np.hypot(step[..., 0], step[..., 1]) / dt
    return {
        "speed": speed,
        "acceleration": np.diff(speed, axis=1) / dt,
        "yaw_rate": wrap_angle(step[..., 2]) / dt,
    }


def kinematic_errors(plans: np.ndarray, targets: np.ndarray, dt: float = DT_S) -> dict[str, np.ndarray]:
    """Per-scene (B,) errors of plans (B, P, 3) against targets (B, P, 3).

    ``ade`` / ``fde``: mean / final xy distance (m); ``speed_rms`` (m/s), ``acceleration_rms`` (m/s^2)
    and ``yaw_rate_rms`` (rad/s): RMS over the frames of the differences of :func:`kinematics` (the
    yaw-rate difference is taken on the wrapped difference of the two yaw increments).
    """
    plans, targets = np.asarray(plans, dtype=np.float64), np.asarray(targets, dtype=np.float64)
    if plans.shape != targets.shape:
        raise ValueError(f"plans {plans.shape} and targets {targets.shape} differ in shape")
    a, b = kinematics(plans, dt), kinematics(targets, dt)
    dyaw = wrap_angle(np.diff(_with_origin(plans)[..., 2], axis=1) - np.diff(_with_origin(targets)[..., 2], axis=1))
    dist = np.linalg.norm(plans[..., :2] - targets[..., :2], axis=-1)  # (B, P)

    def rms(x: np.ndarray) -> np.ndarray:
        return np.sqrt(np.mean(x**2, axis=-1))

    return {
        "ade": dist.mean(-1),
        "fde": dist[:, -1],
        "speed_rms": rms(a["speed"] - b["speed"]),
        "acceleration_rms": rms(a["acceleration"] - b["acceleration"]),
        "yaw_rate_rms": rms(dyaw / dt),
    }


def _tensor_kind(module) -> tuple[torch.dtype, torch.device]:
    """The dtype and device of a module's parameters (float64 on the CPU for one without any)."""
    params = list(module.parameters()) if hasattr(module, "parameters") else []
    if not params:
        return torch.float64, torch.device("cpu")
    return params[0].dtype, params[0].device


BRANCHES = ("both", "rec", "sem")  # what the decoder is given: z_A, z_rec alone (z_sem zeroed), z_sem alone


@torch.no_grad()
def round_trip(tokenizer, trajectories: np.ndarray, batch_size: int = 4096, branches: str = "both") -> np.ndarray:
    """decode(encode(trajectories)) (N, P, 3) float64: z_A = [z_sem; z_rec], no semantic masking, in the
    tokenizer's own dtype and device. ``branches="rec"`` zeroes z_sem before decoding, as the paper's
    semantic masking does in training, and ``"sem"`` zeroes z_rec: which branch carries the geometry."""
    if branches not in BRANCHES:
        raise ValueError(f"branches={branches!r}: one of {BRANCHES}")
    trajectories = np.asarray(trajectories)
    dtype, device = _tensor_kind(tokenizer)
    out = []
    for start in range(0, len(trajectories), batch_size):
        x = torch.as_tensor(trajectories[start : start + batch_size], dtype=dtype, device=device)
        z_sem, z_rec = tokenizer.encode(x)
        z_sem = torch.zeros_like(z_sem) if branches == "rec" else z_sem
        z_rec = torch.zeros_like(z_rec) if branches == "sem" else z_rec
        out.append(tokenizer.decode(torch.cat([z_sem, z_rec], dim=-1)).double().cpu().numpy())
    return np.concatenate(out) if out else np.zeros((0, *trajectories.shape[1:]))


def human_plans(paths: Mapping[str, Path]) -> dict[str, np.ndarray]:
    """``{token: (8, 3)}`` the logged human trajectory of every scene, as the scorer reads it."""
    return {t: read_scene(Path(paths[t])).human_trajectory for t in sorted(paths)}


@dataclass
class CeilingResult:
    """One scored set of plans: ``summary`` (``walt.eval.score.summarize`` of ``rows``), ``errors`` (per
    scene (N,) arrays of :func:`kinematic_errors` against the human, sorted by token) and their means."""

    label: str
    rows: list[dict]
    summary: dict
    errors: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def mean_errors(self) -> dict[str, float]:
        return {k: float(np.mean(v)) for k, v in self.errors.items()}


def ec_transitions(rows: list[dict], reference: list[dict]) -> dict[str, float]:
    """Over the scenes where EC is defined in both (rows matched by token): the fraction that pass EC
    in ``reference`` but fail in ``rows`` (``ec_lost``) and the reverse (``ec_gained``)."""
    ref = {r["token"]: r["v2_ec"] for r in reference}
    pairs = [(ref[r["token"]], r["v2_ec"]) for r in rows if r["token"] in ref]
    pairs = [(a, b) for a, b in pairs if not (math.isnan(a) or math.isnan(b))]
    n = max(len(pairs), 1)
    return {
        "ec_lost": sum(a == 1.0 and b == 0.0 for a, b in pairs) / n,
        "ec_gained": sum(a == 0.0 and b == 1.0 for a, b in pairs) / n,
    }


def score_plans(
    paths: Mapping[str, Path],
    plans,
    references: Mapping[str, np.ndarray],
    *,
    human_filter: bool = True,
    workers: int = 1,
    progress: bool = False,
) -> tuple[list[dict], dict]:
    """(rows, summary) of ``plans`` (``{token: (8, 3)}`` or a baseline name) on the eval stage's scorer."""
    rows = score_split(dict(paths), plans, dict(references), VERSIONS, human_filter, workers, progress)
    return rows, summarize(rows, VERSIONS)


def latent_ceiling(
    tokenizers: Mapping[str, object],
    paths: Mapping[str, Path],
    references: Mapping[str, np.ndarray],
    *,
    include_human: bool = True,
    human_filter: bool = True,
    workers: int = 1,
    progress: bool = False,
    batch_size: int = 4096,
) -> dict[str, CeilingResult]:
    """Score the round trip of the split's human trajectories through each of ``tokenizers``
    (``{label: tokenizer}``) and, with ``include_human``, the human itself (label ``"human"``, the eval
    stage's ``human`` baseline); ``paths`` / ``references``: the split's metric caches and PDM-Closed
    references, as ``walt.eval.split.score_split`` takes them. Results in that order."""
    if include_human and HUMAN in tokenizers:
        raise ValueError(f"{HUMAN!r} names the human's own row; give the tokenizer another label")
    human = human_plans(paths)
    tokens = sorted(human)
    target = np.stack([human[t] for t in tokens])
    out: dict[str, CeilingResult] = {}
    if include_human:
        rows, summary = score_plans(
            paths, HUMAN, references, human_filter=human_filter, workers=workers, progress=progress
        )
        zero = {k: np.zeros(len(tokens)) for k in ERROR_KEYS}
        out[HUMAN] = CeilingResult(HUMAN, rows, summary, zero)
    for label, tokenizer in tokenizers.items():
        recon = round_trip(tokenizer, target, batch_size)
        plans = dict(zip(tokens, recon, strict=True))
        rows, summary = score_plans(
            paths, plans, references, human_filter=human_filter, workers=workers, progress=progress
        )
        out[label] = CeilingResult(label, rows, summary, kinematic_errors(recon, target))
    if include_human:
        for result in out.values():
            result.summary |= ec_transitions(result.rows, out[HUMAN].rows)
    return out


@dataclass(frozen=True)
class CeilingTargets:
    """A round trip that costs the planner nothing: PDMS within ``pdms_gap`` and EC within ``ec_gap`` of
    the human's (fractions, as the summaries hold them), and a mean ADE of at most ``max_ade`` metres."""

    pdms_gap: float = 0.005
    ec_gap: float = 0.05
    max_ade: float = 0.05

    def check(self, result: CeilingResult, human: CeilingResult) -> dict[str, bool]:
        """{"pdms", "ec", "ade"}: whether ``result`` meets each target against ``human``'s row."""
        s, h = result.summary, human.summary
        return {
            "pdms": s["v1_pdms"] >= h["v1_pdms"] - self.pdms_gap,
            "ec": s["v2_ec"] >= h["v2_ec"] - self.ec_gap,
            "ade": result.mean_errors["ade"] <= self.max_ade,
        }
