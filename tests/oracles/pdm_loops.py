"""The PDM sub-metrics with navsim's loops, one proposal, step and object at a time: the oracle the
vectorised ``walt.eval.metrics`` is tested against (they must agree exactly). Test code only."""

from __future__ import annotations

import numpy as np
import shapely

from walt.eval.metrics import (
    LK_DEVIATION,
    LK_STEPS,
    STOPPED_SPEED,
    TTC_LAST_STEP,
    TTC_OFFSETS,
    collision_score,
    is_ahead,
    is_behind,
    relative_angle,
)
from walt.eval.reference import STEPS, WIDTH, path_arc_lengths
from walt.eval.simulate import HEADING, VX, VY, X, Y


def _objects(scene, step: int, keep: np.ndarray) -> np.ndarray:
    polys = scene.object_polygons[step]
    return np.flatnonzero(keep & np.array([p is not None for p in polys], dtype=bool))


def no_at_fault_collisions(scene, states: np.ndarray, area, keep: np.ndarray) -> np.ndarray:
    """NC per proposal in {0, 0.5, 1}; ``keep`` (N,) masks the objects the traffic policy keeps."""
    p_count, steps = states.shape[:2]
    out = np.ones(p_count)
    for p in range(p_count):
        ignore = np.zeros(len(scene.object_tokens), dtype=bool)
        for t in range(steps):
            idx = _objects(scene, t, keep & ~ignore)
            if len(idx) == 0:
                continue
            ego = area.polygons[p, t]
            hits = idx[shapely.intersects(ego, scene.object_polygons[t, idx])]
            for n in hits:
                ignore[n] = True  # each object is judged once per proposal, at its first contact
                out[p] = min(out[p], collision_score(scene, states, area, p, t, n))
    return out


def time_to_collision(scene, states: np.ndarray, area, keep: np.ndarray, version: str):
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
                    angle = relative_angle(states[p, t, [X, Y]], heading, scene.object_polygons[t + k, n])
                    if is_ahead(angle) or (lenient and not is_behind(angle)):
                        out[p] = 0.0
                        break
                    ignore[n] = True
                if out[p] == 0.0:
                    break
    return out


def lane_keeping(scene, area) -> np.ndarray:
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


def path_obstacles(scene, path: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per step (0 ... 39): arc lengths where obstacles enter the ego's corridor along ``path``, and
    their speeds along it (0 for red lights)."""
    line = shapely.LineString(path[:, :2])
    corridor = line.buffer(WIDTH / 2, cap_style="flat")
    grid = path_arc_lengths(path)
    heading = path[:, 2]
    lights = scene.red_lights
    light_hit = shapely.intersects(corridor, lights) if len(lights) else np.zeros(0, dtype=bool)
    light_s = np.array([_entry(line, corridor, p) for p in lights[light_hit]])
    out = []
    for step in range(STEPS):
        polys = scene.object_polygons[step]
        present = np.flatnonzero([p is not None for p in polys])
        hit = present[shapely.intersects(corridor, polys[present])] if len(present) else present
        s_obj = np.array([_entry(line, corridor, polys[n]) for n in hit])
        k = np.clip(np.searchsorted(grid, s_obj), 0, len(path) - 1)
        v = scene.object_velocities[step, hit]
        v_obj = v[:, 0] * np.cos(heading[k]) + v[:, 1] * np.sin(heading[k]) if len(hit) else np.zeros(0)
        s_red = light_s[scene.red_10hz[step][light_hit]] if len(light_s) else np.zeros(0)
        out.append((np.concatenate([s_obj, s_red]), np.concatenate([v_obj, np.zeros(len(s_red))])))
    return out


def _entry(line, corridor, polygon) -> float:
    """The smallest arc length of the part of ``polygon`` inside the corridor."""
    coords = shapely.get_coordinates(shapely.intersection(corridor, polygon))
    return float(shapely.line_locate_point(line, shapely.points(coords)).min()) if len(coords) else np.inf
