"""What the expert did in each scene's 4 s future (the recorded label) and whether it drove cleanly."""

from __future__ import annotations

import numpy as np
import shapely

from walt.data.behavior import CLASS_INDEX, OTHER
from walt.data.synth.roadmap import RoadMap
from walt.data.synth.simulate import DT, Trace
from walt.vehicle import HALF_LENGTH, REAR_TO_CENTER, WIDTH

HORIZON = 4.0
CHECKS = ("drivable", "collision", "red_light", "oncoming")


def recorded_label(trace: Trace, t0: float) -> dict:
    """Class, tags and the events behind them for the scene whose current time is ``t0``.

    Priority as in the label rule: start, then turn, then lane change, else straight; a scene in
    which the ego drives under 2 m is ``other``. A turn or lane change counts when its midpoint
    (half-way through the connector, or across the lane boundary) falls within the 4 s.
    """
    w = _window(t0, len(trace.t))
    ego = trace.ego[w]
    travel = float(np.linalg.norm(np.diff(ego[:, :2], axis=0), axis=1).sum())
    v0 = float(ego[0, 3])
    t1 = t0 + HORIZON
    label = CLASS_INDEX["straight"]
    turns = [e for e in trace.turn_events if t0 <= e[2] <= t1]
    changes = [e for e in trace.lc_events if t0 <= e[2] <= t1]
    if changes:
        label = CLASS_INDEX["left_lane_change" if changes[0][0] > 0 else "right_lane_change"]
    if turns:
        label = CLASS_INDEX["left_turn" if turns[0][0] > 0 else "right_turn"]
    if travel < 2.0:
        label = OTHER
    if v0 < 0.5 and travel >= 2.0:
        label = CLASS_INDEX["start"]
    heading = np.unwrap(ego[:, 2])
    dtheta = abs(float(heading[-1] - heading[0]))
    turn_like = label in (CLASS_INDEX["left_turn"], CLASS_INDEX["right_turn"], OTHER)
    return {
        "behavior": int(label),
        "braking": bool(v0 >= 1.0 and v0 - float(ego[:, 3].min()) >= 2.0),
        "curve": bool(0.15 <= dtheta < 0.5 and not turn_like),
    }


def footprints(trace: Trace) -> np.ndarray:
    """(K, 4, 2) corners of the ego footprint at every step (front-left, rear-left, rear-right, front-right)."""
    x, y, h = trace.ego[:, 0], trace.ego[:, 1], trace.ego[:, 2]
    f = np.stack([np.cos(h), np.sin(h)], -1)
    left = np.stack([-f[:, 1], f[:, 0]], -1)
    c = np.stack([x, y], -1) + REAR_TO_CENTER * f
    signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float)
    return (
        c[:, None] + signs[None, :, 0:1] * HALF_LENGTH * f[:, None] + signs[None, :, 1:2] * (WIDTH / 2) * left[:, None]
    )


def box_polygons(pose: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Shapely polygons of boxes (N,) centred at pose (N, 3)."""
    f = np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], -1)
    left = np.stack([-f[:, 1], f[:, 0]], -1)
    signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float)
    corners = (
        pose[:, None, :2]
        + signs[None, :, 0:1] * (length[:, None, None] / 2) * f[:, None]
        + signs[None, :, 1:2] * (width[:, None, None] / 2) * left[:, None]
    )
    return shapely.polygons(corners)


def step_violations(road: RoadMap, route: list[int], trace: Trace, lengths, widths) -> dict[str, np.ndarray]:
    """(K,) bool per check: what went wrong at each 10 Hz step, measured with the scorer's footprint."""
    corners = footprints(trace)
    k = len(trace.t)
    drivable = road.drivable_area
    shapely.prepare(drivable)
    inside = shapely.contains_xy(drivable, corners[..., 0].ravel(), corners[..., 1].ravel()).reshape(k, 4)
    ego_polys = shapely.polygons(corners)
    collision = np.zeros(k, dtype=bool)
    if trace.agent_pose.shape[1]:
        for i in range(k):
            boxes = box_polygons(trace.agent_pose[i], lengths, widths)
            collision[i] = bool(shapely.intersects(boxes, ego_polys[i]).any())
    route_lanes = road.route_lane_ids(route)
    red = np.zeros(k, dtype=bool)
    for lane_id in route_lanes:
        lane = road.lanes[lane_id]
        if lane.connector and lane.light is not None:
            states = np.array([road.light_state(lane_id, t) == "red" for t in trace.t])
            if states.any():
                red |= states & shapely.intersects(ego_polys, lane.polygon)
    centre = corners.mean(axis=1)
    union = shapely.union_all([road.lanes[i].polygon for i in route_lanes])
    shapely.prepare(union)
    on_route = shapely.contains_xy(union, centre[:, 0], centre[:, 1])
    return {"drivable": ~inside.all(axis=1), "collision": collision, "red_light": red, "oncoming": ~on_route}


def scene_clean(violations: dict[str, np.ndarray], t0: float) -> dict[str, bool]:
    w = _window(t0, len(next(iter(violations.values()))))
    return {name: not bool(v[w].any()) for name, v in violations.items()}


def _window(t0: float, k: int) -> slice:
    """The 10 Hz steps of a scene's future, t0 ... t0 + 4 s."""
    k0 = int(round(t0 / DT))
    return slice(k0, min(k0 + int(round(HORIZON / DT)) + 1, k))
