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
    grid = np.asarray(polygons).reshape(-1, *([1] * (points.ndim - 1)))  # one call for every polygon and point
    return shapely.contains_xy(grid, points[None, ..., 0], points[None, ..., 1])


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


def relative_angle(origin: np.ndarray, heading: float, polygon) -> float:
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


def is_ahead(angle: float) -> bool:
    return bool(angle < np.deg2rad(AHEAD_DEG))


def is_behind(angle: float) -> bool:
    return bool(angle > np.deg2rad(BEHIND_DEG))


def _near(ego_centre: np.ndarray, ego_radius: float, centre: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(..., N) bool: the discs (margin 1e-6 m) overlap; ego_centre (..., 2), centre and radius (..., N[, 2])."""
    with np.errstate(invalid="ignore"):
        gap = np.linalg.norm(ego_centre[..., None, :] - centre, axis=-1)
        return gap <= ego_radius + radius + 1e-6


def _ego_radius(area: EgoArea) -> float:
    c = area.corners
    return float(np.linalg.norm(c[..., :4, :] - c[..., 4:, :], axis=-1).max()) if c.size else 0.0


def no_at_fault_collisions(scene: ScoringScene, states: np.ndarray, area: EgoArea, keep: np.ndarray) -> np.ndarray:
    """NC per proposal in {0, 0.5, 1}; ``keep`` (N,) masks the objects the traffic policy keeps.

    navsim judges each object once per proposal, at the first step the ego polygon intersects it: an
    at-fault collision costs 0 (an agent) or 0.5 (a static object), none with a stopped ego, a
    rear-ending object, or (for a moving agent) unless the ego's front edge touches it or the ego is
    over several lanes or off the drivable area. All (proposal, step, object) intersections are
    tested in one vectorised call; only the first hits are judged.
    """
    p_count, steps = states.shape[:2]
    out = np.ones(p_count)
    present, centre, radius = scene.object_discs
    present, centre, radius = present[:steps] & keep, centre[:steps], radius[:steps]
    near = present[None] & _near(area.corners[..., 4, :], _ego_radius(area), centre[None], radius[None])
    p_idx, t_idx, n_idx = np.nonzero(near)
    hits = np.zeros(near.shape, dtype=bool)
    hits[p_idx, t_idx, n_idx] = shapely.intersects(area.polygons[p_idx, t_idx], scene.object_polygons[t_idx, n_idx])
    for p, n in zip(*np.nonzero(hits.any(1)), strict=True):
        t = int(np.argmax(hits[p, :, n]))  # the first step: the object is ignored afterwards
        out[p] = min(out[p], collision_score(scene, states, area, p, t, n))
    return out


def collision_score(scene: ScoringScene, states: np.ndarray, area: EgoArea, p: int, t: int, n: int) -> float:
    """NC's verdict on proposal p first touching object n at step t: 1 (not at fault), 0.5 (at fault,
    a static object) or 0 (at fault, an agent)."""
    if np.hypot(states[p, t, VX], states[p, t, VY]) <= STOPPED_EGO_SPEED:
        return 1.0  # stopped ego: not at fault
    if scene.object_stopped[n]:
        at_fault = True
    else:
        angle = relative_angle(states[p, t, [X, Y]], states[p, t, HEADING], scene.object_polygons[t, n])
        if is_behind(angle):
            at_fault = False  # rear-ended
        else:
            front = shapely.LineString(area.corners[p, t, [0, 3]])  # FL -> FR
            polygon = scene.object_polygons[t, n]
            at_fault = bool(shapely.intersects(front, polygon)) or bool(area.multiple_lanes_or_non_drivable[p, t])
    if not at_fault:
        return 1.0
    return 0.0 if scene.object_is_agent[n] else 0.5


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
    # deviation > 0.5 m, as "not within 0.5 m" (GEOS answers that from the prepared line's index)
    far = ~shapely.dwithin(scene.centerline, shapely.points(centre), LK_DEVIATION)  # (P, 41)
    out = np.ones(len(far))
    for p in range(len(far)):
        run = 0
        for t in range(far.shape[1]):
            if area.centre_in_intersection[p, t]:
                continue  # neither counts nor resets
            run = run + 1 if far[p, t] else 0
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
    """TTC per proposal in {0, 1}: projections 0, 0.3, 0.6, 0.9 s ahead at the current speed and heading.

    As navsim: for each step t up to the version's horizon at which the ego moves, and each offset k,
    the ego polygon shifted by speed * k * 0.1 s along its heading is tested against the objects of
    step t + k; a hit object ahead (or, over several lanes, off the drivable area or in an
    intersection, anywhere but behind) makes TTC 0, any other hit object is ignored from then on.
    The shifted polygons and their intersections are computed for all (proposal, t, k) at once; the
    hits are then visited in navsim's order (t, then k, then object).
    """
    p_count = states.shape[0]
    out = np.ones(p_count)
    obs_steps = scene.object_polygons.shape[0]
    speed = np.hypot(states[..., VX], states[..., VY])
    steps = np.arange(min(TTC_LAST_STEP[version] + 1, states.shape[1]))
    offsets = np.array(TTC_OFFSETS)
    later = steps[:, None] + offsets[None]  # (T, K) the object step of each projection
    valid = (later < obs_steps)[None] & (speed[:, steps] >= STOPPED_SPEED)[..., None]  # (P, T, K)
    heading = states[:, steps, HEADING]
    direction = np.stack([np.cos(heading), np.sin(heading)], -1)  # (P, T, 2)
    shift = (speed[:, steps, None] * offsets[None, None] * 0.1)[..., None] * direction[:, :, None]  # (P, T, K, 2)
    present, centre, radius = scene.object_discs
    obj_t = np.minimum(later, obs_steps - 1)
    ego_centre = area.corners[:, steps, 4][:, :, None] + shift  # (P, T, K, 2)
    near = _near(ego_centre, _ego_radius(area), centre[obj_t][None], radius[obj_t][None])  # (P, T, K, N)
    near &= valid[..., None] & (present[obj_t] & keep)[None]
    p_idx, t_idx, k_idx, n_idx = np.nonzero(near)
    ring = area.corners[p_idx, steps[t_idx], :4] + shift[p_idx, t_idx, k_idx][:, None]  # (H, 4, 2)
    shifted = shapely.polygons(np.concatenate([ring, ring[:, :1]], axis=1))
    hit = shapely.intersects(shifted, scene.object_polygons[obj_t[t_idx, k_idx], n_idx])
    p_idx, t_idx, k_idx, n_idx = p_idx[hit], t_idx[hit], k_idx[hit], n_idx[hit]
    lenient = area.multiple_lanes_or_non_drivable | area.rear_axle_in_intersection
    for p in np.unique(p_idx):
        ignore: set[int] = set()
        mine = np.flatnonzero(p_idx == p)  # np.nonzero's order: t, then k, then object
        for j in mine:
            t, n = int(steps[t_idx[j]]), int(n_idx[j])
            if n in ignore:
                continue
            polygon = scene.object_polygons[t + TTC_OFFSETS[k_idx[j]], n]
            angle = relative_angle(states[p, t, [X, Y]], states[p, t, HEADING], polygon)
            if is_ahead(angle) or (lenient[p, t] and not is_behind(angle)):
                out[p] = 0.0
                break
            ignore.add(n)
    return out


def history_comfort(scene: ScoringScene, states: np.ndarray) -> np.ndarray:
    """HC (v2): the six comfort checks on the logged past (-1.5 ... -0.2 s) followed by the plan's states."""
    return history_comfort_batch([scene], np.asarray(states)[None])[0]


def history_comfort_batch(scenes: list[ScoringScene], states: np.ndarray) -> np.ndarray:
    """:func:`history_comfort` of ``states`` (S, P, T, 11) in each of S scenes, with one comfort call per
    length of logged past (scenes whose past has the same length are padded and checked together)."""
    out = np.ones(states.shape[:2])
    groups: dict[int, list[tuple[int, np.ndarray]]] = {}
    for i, scene in enumerate(scenes):
        past = history_states(scene)
        if past is not None:
            groups.setdefault(len(past), []).append((i, past))
    for members in groups.values():
        idx = [i for i, _ in members]
        past = np.stack([p for _, p in members])  # (G, H, 11)
        padded = np.concatenate(
            [np.broadcast_to(past[:, None], (len(idx), states.shape[1], *past.shape[1:])), states[idx]], 2
        )
        flat = padded.reshape(-1, *padded.shape[2:])
        out[idx] = comfort(flat, "v2").all(-1).reshape(len(idx), states.shape[1]).astype(np.float64)
    return out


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
