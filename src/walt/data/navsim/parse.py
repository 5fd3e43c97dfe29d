"""Check every frame of a NAVSIM log and gather the fields scenes need into arrays (``LogArrays``).

A malformed frame is recorded with what is wrong with it (``LogArrays.problems``), so that scene
cutting can name it or skip the scenes that use it; only frames naming several logs fail here.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from walt.data.navsim.errors import LogFormatError
from walt.data.navsim.geometry import quaternion_yaw


@dataclass
class LogArrays:
    """The per-frame fields scenes need, parsed and checked once per log."""

    path: str | None
    log_name: str
    map_location: str
    tokens: list[str]
    scene_tokens: list[str]
    timestamps: np.ndarray  # (n,) int64 microseconds
    poses: np.ndarray  # (n, 3) global rear-axle x, y, heading
    dynamics: np.ndarray  # (n, 4) vx, vy, ax, ay in the body frame
    commands: np.ndarray  # (n, 4) one-hot
    has_route: np.ndarray  # (n,) bool
    problems: dict[int, str]  # frame index -> what is wrong with it
    recorded: list[dict | None]  # per frame: the embedded world's label of the scene it is current in


_SHAPES = {
    "ego2global_translation": (3,),
    "ego2global_rotation": (4,),
    "ego_dynamic_state": (4,),
    "driving_command": (4,),
}
REQUIRED_KEYS = ("token", "timestamp", "log_name", "roadblock_ids", *_SHAPES)


def _frame_problem(frame: dict) -> str | None:
    missing = [k for k in REQUIRED_KEYS if k not in frame]
    if missing:
        return f"missing key(s) {', '.join(missing)}"
    for key in ("token", "log_name"):
        if not isinstance(frame[key], str):
            return f"{key} is a {type(frame[key]).__name__}, expected str"
    stamp = frame["timestamp"]
    if not isinstance(stamp, int | np.integer) or isinstance(stamp, bool | np.bool_):
        return f"timestamp is a {type(stamp).__name__}, expected an integer (microseconds)"
    if not 0 <= int(stamp) < 2**63:
        return f"timestamp {stamp} is outside 0 ... 2^63 microseconds"
    if not isinstance(frame["roadblock_ids"], list | tuple | np.ndarray):
        return f"roadblock_ids is a {type(frame['roadblock_ids']).__name__}, expected a list"
    for key, shape in _SHAPES.items():
        try:
            value = np.asarray(frame[key], dtype=np.float64)
        except (TypeError, ValueError):
            return f"{key} is not numeric"
        if value.shape != shape:
            return f"{key} has shape {value.shape}, expected {shape}"
        if not np.isfinite(value).all():
            return f"{key} contains NaN or inf: {value.tolist()}"
    if np.linalg.norm(np.asarray(frame["ego2global_rotation"], dtype=np.float64)) < 1e-9:
        return "ego2global_rotation is a zero quaternion"
    label = frame.get("walt")
    if label is not None and not (
        isinstance(label, dict) and isinstance(label.get("behavior"), int) and -1 <= label["behavior"] <= 5
    ):
        return f"walt label {label!r} is not a dict with an integer behavior in -1 ... 5"
    command = np.asarray(frame["driving_command"], dtype=np.float64)
    if not (np.isin(command, (0.0, 1.0)).all() and command.sum() == 1.0):
        return f"driving_command {command.tolist()} is not one-hot"
    return None


def parse_frames(frames: list[dict], path: str | os.PathLike | None = None) -> LogArrays:
    """Check every frame and gather the fields scenes need into arrays."""
    path = None if path is None else str(path)
    n = len(frames)
    tokens = [str(f.get("token", f"<frame {i}>")) for i, f in enumerate(frames)]
    problems: dict[int, str] = {}
    poses = np.full((n, 3), np.nan)
    dynamics = np.full((n, 4), np.nan)
    commands = np.full((n, 4), np.nan)
    timestamps = np.zeros(n, dtype=np.int64)
    has_route = np.zeros(n, dtype=bool)
    rotations = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    log_names = set()
    for i, frame in enumerate(frames):
        problem = _frame_problem(frame)
        if problem is not None:
            problems[i] = problem
            continue
        log_names.add(frame["log_name"])
        timestamps[i] = int(frame["timestamp"])
        poses[i, :2] = np.asarray(frame["ego2global_translation"], dtype=np.float64)[:2]
        rotations[i] = np.asarray(frame["ego2global_rotation"], dtype=np.float64)
        dynamics[i] = np.asarray(frame["ego_dynamic_state"], dtype=np.float64)
        commands[i] = np.asarray(frame["driving_command"], dtype=np.float64)
        has_route[i] = len(frame["roadblock_ids"]) > 0
    first_frame: dict[str, int] = {}
    for i, token in enumerate(tokens):  # a token names one frame; repeated frames are malformed
        if token in first_frame and i not in problems:
            problems[i] = f"token {token} is also frame {first_frame[token]}'s"
        first_frame.setdefault(token, i)
    poses[:, 2] = np.where(np.isnan(poses[:, 0]), np.nan, quaternion_yaw(rotations))
    if len(log_names) > 1:
        raise LogFormatError(path, None, f"frames name several logs: {sorted(log_names)}")
    stem = os.path.splitext(os.path.basename(path))[0] if path else ""
    ok = [f for i, f in enumerate(frames) if i not in problems]
    return LogArrays(
        path=path,
        log_name=log_names.pop() if log_names else stem,
        map_location=str(ok[0].get("map_location", "")) if ok else "",
        tokens=tokens,
        scene_tokens=[str(f.get("scene_token", "")) for f in frames],
        timestamps=timestamps,
        poses=poses,
        dynamics=dynamics,
        commands=commands,
        has_route=has_route,
        problems=problems,
        recorded=[f.get("walt") if i not in problems else None for i, f in enumerate(frames)],
    )
