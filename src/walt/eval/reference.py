"""The PDM-Closed reference of a scene: the best of 15 IDM proposals, planned from the present only.

Like navsim's metric caching runs PDM-Closed once per scene: three paths (the route centerline and
its +-1 m parallels) x five IDM target speeds (0.2 ... 1.0 x the lane's speed limit, 15 m/s when
unknown) give 15 proposals over 4 s at 0.1 s. They see only the *current* detections, forecast at
constant velocity, and the *current* traffic lights (a red on-route connector is a standing
obstacle); they are tracked with the scorer's LQR + bicycle and scored with the scorer's
sub-metrics on that forecast (NC, DAC, DDC multiplicative; EP, TTC, C weighted 5, 5, 2); the best
proposal's simulated poses are the reference. It never looks at the logged future.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import shapely

from walt.eval import metrics as m
from walt.eval.comfort import comfort
from walt.eval.scene import TRACK_STOPPED_SPEED, ScoringScene, box_corners, polygons_from_corners
from walt.eval.simulate import DT, STEPS, principal_value, simulate
from walt.vehicle import LENGTH, REAR_TO_CENTER, WIDTH

OFFSETS = (0.0, -1.0, 1.0)  # m, lateral offsets of the centerline (left positive)
SPEED_FRACTIONS = (0.2, 0.4, 0.6, 0.8, 1.0)
FALLBACK_SPEED_LIMIT = 15.0  # m/s


@dataclass(frozen=True)
class IDMConfig:
    min_gap: float = 1.0  # m
    headway: float = 1.5  # s
    accel_max: float = 1.5  # m/s^2
    decel_max: float = 3.0  # m/s^2
    exponent: float = 10.0  # free-road term (v / v0)^delta


def path_arc_lengths(poses: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=-1))])


def offset_path(poses: np.ndarray, offset: float) -> np.ndarray:
    """The path (M, 3) shifted ``offset`` m to its left (negative: right), headings kept."""
    normal = np.stack([-np.sin(poses[:, 2]), np.cos(poses[:, 2])], -1)
    return np.concatenate([poses[:, :2] + offset * normal, poses[:, 2:3]], -1)


def path_poses(poses: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Poses at arc lengths ``s`` along the path (clipped to its ends), heading interpolated unwrapped."""
    grid = path_arc_lengths(poses)
    heading = np.unwrap(poses[:, 2])
    out = np.stack([np.interp(s, grid, poses[:, 0]), np.interp(s, grid, poses[:, 1]), np.interp(s, grid, heading)], -1)
    out[..., 2] = principal_value(out[..., 2])
    return out


def forecast_scene(scene: ScoringScene) -> ScoringScene:
    """The scene as PDM-Closed sees it: current objects at constant velocity for 4 s; red lights held."""
    present = np.array([p is not None for p in scene.object_polygons[0]], dtype=bool)
    n = int(present.sum())
    t = np.arange(STEPS + 1) * DT
    centre0 = scene.object_centres[0, present]
    vel = scene.object_velocities[0, present] if n else np.zeros((0, 2))
    centres = centre0[None] + t[:, None, None] * vel[None]
    poses = np.concatenate(
        [centres, np.broadcast_to(scene.object_headings[0, present][None, :, None], (len(t), n, 1))], -1
    )
    sizes = np.broadcast_to(scene.object_sizes[present][None], (len(t), n, scene.object_sizes.shape[-1]))
    speed = np.hypot(vel[:, 0], vel[:, 1])
    red = np.broadcast_to(scene.red_10hz[:1], scene.red_10hz.shape)  # the current lights, held
    return replace(
        scene,
        object_tokens=scene.object_tokens[present],
        object_is_agent=scene.object_is_agent[present],
        # the scorer's NC (nuPlan's is_track_stopped default, as navsim's PDM-Closed scores its proposals);
        # its IDM leading-agent logic has no threshold (an agent's projected speed, 0 for static objects)
        object_stopped=~scene.object_is_agent[present] | (speed <= TRACK_STOPPED_SPEED),
        object_polygons=polygons_from_corners(box_corners(poses, sizes)),
        object_centres=centres,
        object_velocities=np.broadcast_to(vel[None], (len(t), n, 2)),
        object_headings=poses[..., 2],
        object_sizes=scene.object_sizes[present],
        red_10hz=red,
    )


def path_obstacles(scene: ScoringScene, path: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per step (0 ... 39): arc lengths where obstacles enter the ego's corridor along ``path``, and
    their speeds along it (0 for red lights). Every step's objects are intersected with the corridor
    in one call, and every entry point is located on the path in one call."""
    line = shapely.LineString(path[:, :2])
    corridor = line.buffer(WIDTH / 2, cap_style="flat")
    shapely.prepare(corridor)
    grid = path_arc_lengths(path)
    heading = path[:, 2]
    lights = scene.red_lights
    light_hit = shapely.intersects(corridor, lights) if len(lights) else np.zeros(0, dtype=bool)
    light_s = _entries(line, corridor, lights[light_hit])
    polys = scene.object_polygons[:STEPS]
    t_idx, n_idx = np.nonzero(polys != None)  # noqa: E711 (elementwise on an object array)
    hit = shapely.intersects(corridor, polys[t_idx, n_idx])
    t_idx, n_idx = t_idx[hit], n_idx[hit]  # np.nonzero's order: by step, then object
    s_all = _entries(line, corridor, polys[t_idx, n_idx])
    bounds = np.searchsorted(t_idx, np.arange(STEPS + 1))
    out = []
    for step in range(STEPS):
        sl = slice(bounds[step], bounds[step + 1])
        s_obj, objects = s_all[sl], n_idx[sl]
        k = np.clip(np.searchsorted(grid, s_obj), 0, len(path) - 1)
        v = scene.object_velocities[step, objects]
        v_obj = v[:, 0] * np.cos(heading[k]) + v[:, 1] * np.sin(heading[k]) if len(objects) else np.zeros(0)
        s_red = light_s[scene.red_10hz[step][light_hit]] if len(light_s) else np.zeros(0)
        out.append((np.concatenate([s_obj, s_red]), np.concatenate([v_obj, np.zeros(len(s_red))])))
    return out


def _entries(line, corridor, polygons: np.ndarray) -> np.ndarray:
    """For each polygon, the smallest arc length along ``line`` of its part inside the corridor (inf if none)."""
    out = np.full(len(polygons), np.inf)
    if not len(polygons):
        return out
    coords, owner = shapely.get_coordinates(shapely.intersection(corridor, polygons), return_index=True)
    if len(coords):
        np.minimum.at(out, owner, locate_on_line(shapely.get_coordinates(line), coords, WIDTH / 2))
    return out


LOCATE_CANDIDATES = 16  # nearest segments examined per point


def locate_on_line(vertices: np.ndarray, points: np.ndarray, reach: float) -> np.ndarray:
    """``shapely.line_locate_point`` of ``points`` (Q, 2) on the polyline ``vertices`` (M, 2), equal to
    GEOS's to the last bit, fast for points within ``reach`` of the line.

    GEOS projects a point onto its nearest segment (the first one on ties) and returns the length
    along the line to there; it tries every segment. Here only the segments whose midpoints lie
    within ``reach`` + half the longest segment are tried (every segment within ``reach`` of the point
    is among them), found with a k-d tree, and evaluated with GEOS's formulas. A point whose nearest
    candidate is farther than ``reach`` (a nearer segment may be missing), or with more candidates
    than ``LOCATE_CANDIDATES``, is left to GEOS itself.
    """
    from scipy.spatial import cKDTree

    a, b = vertices[:-1], vertices[1:]
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    len2 = dx * dx + dy * dy
    length = np.sqrt(len2)
    start = np.concatenate([[0.0], np.cumsum(length)[:-1]])
    n = len(a)
    k = min(LOCATE_CANDIDATES, n)
    dist, seg = cKDTree(0.5 * (a + b)).query(points, k=k, distance_upper_bound=reach + length.max() / 2 + 1e-3)
    dist, seg = dist.reshape(len(points), k), seg.reshape(len(points), k)
    fallback = (seg[:, 0] == n) | (np.isfinite(dist[:, -1]) & (k < n))  # none, or possibly more than k
    seg = np.sort(seg, axis=1)  # by segment index: argmin below keeps the first of equal distances
    ok = seg < n
    s = np.where(ok, seg, 0)
    px, py = points[:, 0, None], points[:, 1, None]
    ax, ay, sx, sy, l2 = a[s, 0], a[s, 1], dx[s], dy[s], len2[s]
    with np.errstate(invalid="ignore", divide="ignore"):  # zero-length segments: GEOS's point distance, r = 0
        r = np.where(l2 > 0, ((px - ax) * sx + (py - ay) * sy) / l2, 0.0)
        across = np.abs(((ay - py) * sx - (ax - px) * sy) / l2) * np.sqrt(l2)
    to_a = np.sqrt((px - ax) ** 2 + (py - ay) ** 2)
    to_b = np.sqrt((px - b[s, 0]) ** 2 + (py - b[s, 1]) ** 2)
    d = np.where(ok, np.where(r <= 0.0, to_a, np.where(r >= 1.0, to_b, across)), np.inf)
    j = np.argmin(d, axis=1)
    rows = np.arange(len(points))
    fallback |= d[rows, j] > reach  # a nearer segment could lie outside the candidates
    sj, rj = s[rows, j], r[rows, j]
    out = np.where(rj <= 0.0, start[sj], np.where(rj <= 1.0, start[sj] + rj * length[sj], start[sj] + length[sj]))
    if fallback.any():
        out[fallback] = shapely.line_locate_point(shapely.LineString(vertices), shapely.points(points[fallback]))
    return out


def start_on_path(scene: ScoringScene, path: np.ndarray) -> float:
    """The ego's arc length along ``path`` at t = 0."""
    return float(shapely.line_locate_point(shapely.LineString(path[:, :2]), shapely.Point(scene.ego_state[:2])))


def idm_proposal(
    scene: ScoringScene, path: np.ndarray, obstacles, target_speed: float, idm: IDMConfig, start: float | None = None
) -> np.ndarray:
    """Rear-axle poses (41, 3) of an IDM rollout along ``path`` toward ``target_speed`` (from ``start``,
    the ego's arc length on the path, :func:`start_on_path` when not given)."""
    s = start_on_path(scene, path) if start is None else float(start)
    v = max(0.0, float(scene.ego_state[3]))
    front = REAR_TO_CENTER + LENGTH / 2  # rear axle to front bumper
    out = [s]
    for step in range(STEPS):
        obs_s, obs_v = obstacles[step]
        accel = 1 - (v / max(target_speed, 1e-3)) ** idm.exponent
        ahead = obs_s > s + front - 0.5  # not what the ego already overlaps from behind
        if ahead.any():
            k = np.argmin(np.where(ahead, obs_s, np.inf))
            gap = max(obs_s[k] - (s + front), 0.01)
            dv = v - max(obs_v[k], 0.0)
            desired = idm.min_gap + v * idm.headway + v * dv / (2 * np.sqrt(idm.accel_max * idm.decel_max))
            accel -= (max(desired, 0.0) / gap) ** 2
        accel = float(np.clip(idm.accel_max * accel, -idm.decel_max, idm.accel_max))
        v_next = max(0.0, v + DT * accel)
        s += DT * (v + v_next) / 2
        v = v_next
        out.append(s)
    return path_poses(path, np.array(out))


def proposals(
    scene: ScoringScene, speed_limit: float | None = None, idm: IDMConfig = IDMConfig()
) -> tuple[ScoringScene, np.ndarray, float]:
    """PDM-Closed's view of the scene (constant-velocity forecasts, lights held), its 15 IDM proposals
    (15, 41, 3) (the centerline and its parallels x the speed fractions) and the speed limit used."""
    seen = forecast_scene(scene)
    limit = speed_limit if speed_limit and speed_limit > 0 else FALLBACK_SPEED_LIMIT
    out = []
    for offset in OFFSETS:
        path = offset_path(scene.centerline_poses, offset)
        obstacles, start = path_obstacles(seen, path), start_on_path(seen, path)
        for fraction in SPEED_FRACTIONS:
            out.append(idm_proposal(seen, path, obstacles, fraction * limit, idm, start))
    return seen, np.stack(out), limit


def pdm_closed(scene: ScoringScene, speed_limit: float | None = None, idm: IDMConfig = IDMConfig()) -> dict:
    """The best proposal: ``poses`` (41, 3) its global rear-axle IDM poses, its index and scores.

    As navsim's PDM-Closed, the proposals are tracked and scored to choose, but the reference is the
    chosen proposal's own IDM poses (``PDMGenerator.generate_trajectory``), not its tracked states:
    the scorer tracks it again like any plan.
    """
    seen, refs, limit = proposals(scene, speed_limit, idm)
    states = simulate(np.broadcast_to(scene.ego_state, (len(refs), 7)), refs)
    area = m.ego_area(seen, states)
    keep = np.ones(len(seen.object_tokens), dtype=bool)
    nc = m.no_at_fault_collisions(seen, states, area, keep)
    dac = m.drivable_area_compliance(area)
    ddc = m.driving_direction_compliance(area, "v1")
    ttc = m.time_to_collision(seen, states, area, keep, "v1")
    c = comfort(states, "v1").all(-1).astype(np.float64)
    multiplier = nc * dac * ddc
    progress = m.raw_progress(seen, area) * multiplier
    best = progress.max()
    ep = progress / best if best > m.PROGRESS_THRESHOLD else np.where(multiplier > 0, 1.0, 0.0)
    score = multiplier * (5 * ep + 5 * ttc + 2 * c) / 12
    k = int(np.argmax(score))
    return {
        "poses": refs[k].copy(),
        "proposal": k,
        "offset": OFFSETS[k // len(SPEED_FRACTIONS)],
        "speed": SPEED_FRACTIONS[k % len(SPEED_FRACTIONS)] * limit,
        "score": float(score[k]),
    }
