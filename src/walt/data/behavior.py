"""Behaviour classes of a scene, from its history and 4 s target, by a fixed documented rule.

The six classes are those of the WALT paper's representation analysis; ``other`` (-1) covers
standing still, reversing and anything the rule cannot call, and is excluded from the analysis.
The embedded world records the manoeuvre it drove; this rule is what labels real logs.

Rule (all quantities in the current rear-axle frame; ``p_k`` the target poses at 0.5 k s,
``p_0 = 0``; ``L`` the length of the polyline ``p_0 ... p_8``; ``x``, ``y`` those of ``p_8`` and
``theta`` the heading change from ``p_0`` to ``p_8``, unwrapped so that U-turns keep their side):

1. reversing: the segments, projected on the heading at their start, sum to < -0.5 m -> other
2. ``start``: current speed < 0.5 m/s, under 1.0 m driven over the 1.5 s history, ``L >= 2 m``
3. standing, ``L < 2 m``                                                 -> other
4. turn, ``|theta| >= 0.5 rad`` (about 29 deg)                           -> left_turn / right_turn by sign
5. lane change: a path whose heading moves monotonically from 0 to ``theta`` ends with
   ``y`` between 0 and ``L sin(theta)``; lateral displacement beyond that envelope by >= 1.0 m
   needs an S-shaped path, i.e. a lane change -> left / right by the sign of the excess. A lane
   change still under way at 4 s counts too once its heading has turned back: ``|y| >= 1 m``,
   the heading peak (>= 0.03 rad) on the side of ``y``, and ``|theta|`` at least 30% below the peak.
   (One whose heading has not started back yet looks like a bend and stays ``straight``.)
6. otherwise ``straight`` (curved roads included).

Tags: ``braking`` if the current speed is >= 1 m/s and some 0.5 s segment of the target is driven
>= 2 m/s slower than that; ``curve`` if ``0.15 <= |theta| < 0.5 rad`` and the class is not
``other`` (bends of the road, not turns).
"""

from __future__ import annotations

import numpy as np

RULE_VERSION = 2  # bump when the rule below changes: it keys the scene-index caches

BEHAVIOR_CLASSES = ("left_lane_change", "left_turn", "right_lane_change", "right_turn", "start", "straight")
OTHER = -1
CLASS_INDEX = {name: i for i, name in enumerate(BEHAVIOR_CLASSES)}

REVERSE_M = -0.5
START_MAX_SPEED = 0.5
START_MAX_HISTORY_M = 1.0
MOVE_MIN_M = 2.0
TURN_HEADING_RAD = 0.5
LANE_CHANGE_EXCESS_M = 1.0
LANE_CHANGE_PEAK_RAD = 0.03
LANE_CHANGE_RETURN = 0.3
BRAKE_MIN_SPEED = 1.0
BRAKE_DROP = 2.0
CURVE_HEADING_RAD = 0.15
POSE_INTERVAL_S = 0.5


def label_behavior(
    history: np.ndarray, trajectory: np.ndarray, ego_status: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Classes and tags of N scenes.

    Args:
        history: (N, H, 3) poses at -1.5 ... 0 s (last row zero).
        trajectory: (N, 8, 3) target poses at 0.5 ... 4 s.
        ego_status: (N, 8) current velocity, acceleration, command.

    Returns:
        behavior (N,) int8 in ``0..5`` or ``OTHER``; braking (N,) bool; curve (N,) bool.
    """
    history = np.asarray(history, dtype=np.float64)
    traj = np.asarray(trajectory, dtype=np.float64)
    n = traj.shape[0]
    path = np.concatenate([np.zeros((n, 1, 2)), traj[:, :, :2]], axis=1)  # (N, 9, 2)
    seg = np.linalg.norm(np.diff(path, axis=1), axis=-1)  # (N, 8) metres per 0.5 s
    length = seg.sum(axis=1)
    hist_length = np.linalg.norm(np.diff(history[:, :, :2], axis=1), axis=-1).sum(axis=1)
    speed = np.linalg.norm(np.asarray(ego_status, dtype=np.float64)[:, 0:2], axis=1)
    headings = np.concatenate([np.zeros((n, 1)), traj[:, :, 2]], axis=1)
    theta = np.unwrap(headings, axis=1)[:, -1]  # heading change over 4 s, beyond +-pi for U-turns
    y = traj[:, -1, 1]
    step = np.diff(path, axis=1)  # (N, 8, 2)
    along = step[..., 0] * np.cos(headings[:, :-1]) + step[..., 1] * np.sin(headings[:, :-1])
    progress = along.sum(axis=1)  # metres driven along the vehicle's own heading (negative: reversing)

    reach = length * np.sin(np.clip(theta, -np.pi / 2, np.pi / 2))  # the envelope is only used below 0.5 rad
    excess = y - np.clip(y, np.minimum(0.0, reach), np.maximum(0.0, reach))

    unwrapped = np.unwrap(headings, axis=1)
    peak = unwrapped[np.arange(n), np.argmax(np.abs(unwrapped), axis=1)]
    returning = (
        (np.abs(y) >= LANE_CHANGE_EXCESS_M)
        & (np.sign(peak) == np.sign(y))
        & (np.abs(peak) >= LANE_CHANGE_PEAK_RAD)
        & (np.abs(theta) <= (1.0 - LANE_CHANGE_RETURN) * np.abs(peak))
    )
    side = np.where(np.abs(excess) >= LANE_CHANGE_EXCESS_M, np.sign(excess), np.where(returning, np.sign(y), 0.0))
    behavior = np.full(n, CLASS_INDEX["straight"], dtype=np.int8)
    behavior[side > 0] = CLASS_INDEX["left_lane_change"]
    behavior[side < 0] = CLASS_INDEX["right_lane_change"]
    turn = np.abs(theta) >= TURN_HEADING_RAD
    behavior[turn & (theta > 0)] = CLASS_INDEX["left_turn"]
    behavior[turn & (theta < 0)] = CLASS_INDEX["right_turn"]
    behavior[length < MOVE_MIN_M] = OTHER
    start = (speed < START_MAX_SPEED) & (hist_length < START_MAX_HISTORY_M) & (length >= MOVE_MIN_M)
    behavior[start] = CLASS_INDEX["start"]
    behavior[progress < REVERSE_M] = OTHER

    braking = (speed >= BRAKE_MIN_SPEED) & (speed - seg.min(axis=1) / POSE_INTERVAL_S >= BRAKE_DROP)
    curve = (np.abs(theta) >= CURVE_HEADING_RAD) & ~turn & (behavior != OTHER)
    return behavior, braking, curve


def class_name(label: int) -> str:
    return "other" if label == OTHER else BEHAVIOR_CLASSES[label]
