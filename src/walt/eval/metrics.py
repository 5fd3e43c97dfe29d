"""The PDM score's sub-metrics for proposals simulated in one scene (navsim's ``PDMScorer``).

Every function takes a :class:`~walt.eval.scene.ScoringScene` and the simulated states of P
proposals (P, 41, 11), and returns one value per proposal. Point-in-polygon tests are strict
interiors (shapely ``contains_xy``), as navsim's ``points_in_polygons``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from walt.eval.comfort import comfort
from walt.eval.scene import ScoringScene
from walt.eval.simulate import HEADING, VX, VY, X, Y, footprint

STOPPED_EGO_SPEED = 0.05  # m/s
STOPPED_SPEED = 0.005  # m/s, TTC's "moving" threshold (of the ego)
# navsim calls nuPlan's is_agent_ahead / is_agent_behind without a tolerance: their defaults, 30 and 150 deg
AHEAD_DEG, BEHIND_DEG = 30.0, 150.0
TTC_OFFSETS = (0, 3, 6, 9)  # steps of 0.1 s
TTC_LAST_STEP = {"v1": 40, "v2": 31}
DDC_HORIZON = 10
DDC_THRESHOLDS = (2.0, 6.0)
LK_DEVIATION, LK_STEPS = 0.5, 20
PROGRESS_THRESHOLD = 5.0  # m


def _contains(polygons: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(K, ...) bool: point (..., 2) strictly inside polygon k."""
    if len(polygons) == 0:
        return np.zeros((0, *points.shape[:-1]), dtype=bool)
    return np.stack([shapely.contains_xy(p, points[..., 0], points[..., 1]) for p in polygons])


@dataclass
class EgoArea:
    """Per proposal and step (P, 41): navsim's ego-area flags and the points they come from."""

    corners: np.ndarray  # (P, 41, 5, 2): FL, RL, RR, FR, centre
    polygons: np.ndarray  # (P, 41) shapely
    multiple_lanes: np.ndarray
    non_drivable: np.ndarray
    oncoming: np.ndarray
    centre_in_intersection: np.ndarray
    rear_axle_in_intersection: np.ndarray

    @property
    def multiple_lanes_or_non_drivable(self) -> np.ndarray:
        return self.multiple_lanes | self.non_drivable


def ego_area(scene: ScoringScene, states: np.ndarray) -> EgoArea:
    pts = footprint(states)  # (P, 41, 5, 2)
    corners, centre = pts[..., :4, :], pts[..., 4, :]
    in_lane = _contains(scene.lanes, corners)  # (L, P, 41, 4)
    touched = in_lane.any(-1)  # (L, P, 41)
    multiple = (touched.sum(0) > 1) & ~in_lane.all(-1).any(0)
    in_drivable = _contains(scene.drivable, corners).any(0)  # (P, 41, 4)
    non_drivable = in_drivable.sum(-1) < 4
    centre_in_route = _contains(scene.lanes[scene.on_route], centre).any(0)
    inter = scene.layers["INTERSECTION"]
    ring = np.concatenate([corners, corners[..., :1, :]], axis=-2)
    return EgoArea(
        corners=pts,
        polygons=shapely.polygons(ring),
        multiple_lanes=multiple,
        non_drivable=non_drivable,
        oncoming=~centre_in_route,
        centre_in_intersection=_contains(inter, centre).any(0),
        rear_axle_in_intersection=_contains(inter, states[..., [X, Y]]).any(0),
    )


def _angle(origin: np.ndarray, heading: float, polygon) -> float:
    """Angle (rad) between the ego heading and the vector from the rear axle ``origin`` to the object's
    centroid, computed as nuPlan's ``get_agent_relative_angle`` (which navsim's NC and TTC use): the
    arccos of the dot product with the normalised vector. That is NaN when rounding puts the dot
    product just beyond +-1 (an object exactly in line with the ego), and NaN is neither "ahead" nor
    "behind" there; walt keeps that.
    """
    centroid = shapely.get_coordinates(shapely.centroid(polygon))[0]
    agent = np.array([centroid[0] - origin[0], centroid[1] - origin[1]])
    ego = np.array([np.cos(heading), np.sin(heading)])
    with np.errstate(invalid="ignore", divide="ignore"):
        return float(np.arccos(np.dot(ego, agent / np.linalg.norm(agent))))


def _is_ahead(angle: float) -> bool:
    return bool(angle < np.deg2rad(AHEAD_DEG))


def _is_behind(angle: float) -> bool:
    return bool(angle > np.deg2rad(BEHIND_DEG))


def _objects(scene: ScoringScene, step: int, keep: np.ndarray) -> np.ndarray:
    """Indices of the objects present at ``step`` (and in ``keep``)."""
    polys = scene.object_polygons[step]
    return np.flatnonzero(keep & np.array([p is not None for p in polys], dtype=bool))


def no_at_fault_collisions(scene: ScoringScene, states: np.ndarray, area: EgoArea, keep: np.ndarray) -> np.ndarray:
    """NC per proposal in {0, 0.5, 1}; ``keep`` (N,) masks the objects the traffic policy keeps."""
    p_count, steps = states.shape[:2]
    out = np.ones(p_count)
    speed = np.hypot(states[..., VX], states[..., VY])
    for p in range(p_count):
        ignore = np.zeros(len(scene.object_tokens), dtype=bool)
        for t in range(steps):
            idx = _objects(scene, t, keep & ~ignore)
            if len(idx) == 0:
                continue
            ego = area.polygons[p, t]
            hits = idx[shapely.intersects(ego, scene.object_polygons[t, idx])]
            for n in hits:
                ignore[n] = True  # each object is judged once per proposal
                if speed[p, t] <= STOPPED_EGO_SPEED:
                    continue  # stopped ego: not at fault
                if scene.object_stopped[n]:
                    at_fault = True
                else:
                    angle = _angle(states[p, t, [X, Y]], states[p, t, HEADING], scene.object_polygons[t, n])
                    if _is_behind(angle):
                        at_fault = False  # rear-ended
                    else:
                        front = shapely.LineString(area.corners[p, t, [0, 3]])  # FL -> FR
                        at_fault = bool(shapely.intersects(front, scene.object_polygons[t, n])) or bool(
                            area.multiple_lanes_or_non_drivable[p, t]
                        )
                if at_fault:
                    out[p] = min(out[p], 0.0 if scene.object_is_agent[n] else 0.5)
    return out


def drivable_area_compliance(area: EgoArea) -> np.ndarray:
    return (~area.non_drivable.any(-1)).astype(np.float64)


def driving_direction_compliance(area: EgoArea, version: str) -> np.ndarray:
    centre = area.corners[..., 4, :]
    step = np.zeros(centre.shape[:2])
    step[:, 1:] = np.linalg.norm(np.diff(centre, axis=1), axis=-1)
    counted = area.oncoming & (~area.centre_in_intersection if version == "v2" else True)
    step = np.where(counted, step, 0.0)
    csum = np.concatenate([np.zeros((len(step), 1)), np.cumsum(step, axis=1)], axis=1)
    t = np.arange(step.shape[1])
    window = csum[:, t + 1] - csum[:, np.maximum(0, t - DDC_HORIZON)]  # sum of steps max(0, t-10) .. t
    worst = window.max(-1)
    return np.where(worst < DDC_THRESHOLDS[0], 1.0, np.where(worst < DDC_THRESHOLDS[1], 0.5, 0.0))


def traffic_light_compliance(scene: ScoringScene, area: EgoArea) -> np.ndarray:
    out = np.ones(area.polygons.shape[0])
    if len(scene.red_lights) == 0:
        return out
    hit = shapely.intersects(area.polygons[..., None], scene.red_lights[None, None, :])  # (P, 41, R)
    return np.where((hit & scene.red_10hz[None]).any(axis=(1, 2)), 0.0, 1.0)


def lane_keeping(scene: ScoringScene, area: EgoArea) -> np.ndarray:
    centre = area.corners[..., 4, :]
    dev = shapely.distance(scene.centerline, shapely.points(centre))  # (P, 41)
    out = np.ones(len(dev))
    for p in range(len(dev)):
        run = 0
        for t in range(dev.shape[1]):
            if area.centre_in_intersection[p, t]:
                continue  # neither counts nor resets
            run = run + 1 if dev[p, t] > LK_DEVIATION else 0
            if run >= LK_STEPS:
                out[p] = 0.0
                break
    return out


def raw_progress(scene: ScoringScene, area: EgoArea) -> np.ndarray:
    centre = area.corners[..., 4, :]
    start = shapely.line_locate_point(scene.centerline, shapely.points(centre[:, 0]))
    end = shapely.line_locate_point(scene.centerline, shapely.points(centre[:, -1]))
    return np.maximum(0.0, end - start)


def time_to_collision(scene: ScoringScene, states: np.ndarray, area: EgoArea, keep: np.ndarray, version: str):
    """TTC per proposal in {0, 1}: projections 0, 0.3, 0.6, 0.9 s ahead at the current speed and heading."""
    p_count = states.shape[0]
    out = np.ones(p_count)
    speed = np.hypot(states[..., VX], states[..., VY])
    last = TTC_LAST_STEP[version]
    for p in range(p_count):
        ignore = np.zeros(len(scene.object_tokens), dtype=bool)
        for t in range(last + 1):
            if out[p] == 0.0:
                break
            if speed[p, t] < STOPPED_SPEED:
                continue
            heading = states[p, t, HEADING]
            direction = np.array([np.cos(heading), np.sin(heading)])
            lenient = area.multiple_lanes_or_non_drivable[p, t] or area.rear_axle_in_intersection[p, t]
            for k in TTC_OFFSETS:
                if t + k >= scene.object_polygons.shape[0]:
                    break
                idx = _objects(scene, t + k, keep & ~ignore)
                if len(idx) == 0:
                    continue
                shift = speed[p, t] * k * 0.1 * direction
                ego = shapely.transform(area.polygons[p, t], lambda c, s=shift: c + s)
                hits = idx[shapely.intersects(ego, scene.object_polygons[t + k, idx])]
                for n in hits:
                    angle = _angle(states[p, t, [X, Y]], heading, scene.object_polygons[t + k, n])
                    if _is_ahead(angle) or (lenient and not _is_behind(angle)):
                        out[p] = 0.0
                        break
                    ignore[n] = True
                if out[p] == 0.0:
                    break
    return out


def history_comfort(scene: ScoringScene, states: np.ndarray) -> np.ndarray:
    """HC (v2): the six comfort checks on the logged past (-1.5 ... -0.2 s) followed by the plan's states."""
    past = history_states(scene)
    if past is None:
        return np.ones(len(states))
    padded = np.concatenate([np.broadcast_to(past[None], (len(states), *past.shape)), states], axis=1)
    return comfort(padded, "v2").all(-1).astype(np.float64)


def history_states(scene: ScoringScene) -> np.ndarray | None:
    """The logged past at 0.1 s from its first time, the last sample dropped, as (S, 11) states."""
    times, past = scene.past_times, scene.past_states
    if len(times) < 2:
        return None
    grid = np.arange(times[0], times[-1], 0.1)[:-1]
    out = np.zeros((len(grid), 11))
    for k in range(7):
        values = np.unwrap(past[:, k]) if k == HEADING else past[:, k]
        out[:, k] = np.interp(grid, times, values)
    return out
