"""Metric caches of the embedded world, built from the logged frames (the format, its reader and
writer: ``walt.eval.metric_cache``)."""

from __future__ import annotations

import numpy as np
from shapely.geometry import Point

from walt.data.navsim.geometry import absolute_to_relative, quaternion_yaw, relative_to_absolute
from walt.data.synth.logwriter import route_centerline
from walt.data.synth.roadmap import LAYERS, RoadMap
from walt.eval.metric_cache import FORMAT, FORMAT_VERSION
from walt.vehicle import REAR_TO_CENTER

MAP_RADIUS = 100.0
STEPS_5S = 51


def _pose(frame: dict) -> np.ndarray:
    return np.array([*frame["ego2global_translation"][:2], quaternion_yaw(frame["ego2global_rotation"])])


def _ego_state(frame: dict) -> np.ndarray:
    return np.array([*_pose(frame), *np.asarray(frame["ego_dynamic_state"], dtype=float)])


def observed_objects(frames: list[dict], times: np.ndarray) -> dict:
    """Objects of frames (t = 0 ... 5 s at 2 Hz) interpolated at 0.1 s with navsim's rules."""
    sightings: dict[str, list] = {}
    meta: dict[str, tuple] = {}
    for t_frame, frame in zip(times, frames, strict=True):
        ego = _pose(frame)
        anns = frame["anns"]
        if len(anns["track_tokens"]) == 0:
            continue
        boxes = np.asarray(anns["gt_boxes"])
        centre = relative_to_absolute(np.column_stack([boxes[:, :2], boxes[:, 6]]), ego)
        vel = np.asarray(anns["gt_velocity_3d"])[:, :2]
        c, s = np.cos(ego[2]), np.sin(ego[2])
        vel_g = np.stack([c * vel[:, 0] - s * vel[:, 1], s * vel[:, 0] + c * vel[:, 1]], -1)
        for j, token in enumerate(anns["track_tokens"]):
            sightings.setdefault(token, []).append((t_frame, *centre[j], *vel_g[j]))
            meta.setdefault(token, (str(anns["gt_names"][j]), boxes[j, 3:6].copy(), vel_g[j].copy(), centre[j, 2]))
    tokens = sorted(sightings)
    grid = np.round(np.arange(STEPS_5S) * 0.1, 6)
    poses = np.full((STEPS_5S, len(tokens), 3), np.nan)
    velocities = np.full((STEPS_5S, len(tokens), 2), np.nan)
    for n, token in enumerate(tokens):
        samples = np.array(sightings[token])  # (S, 6): t, x, y, heading, vx, vy
        if len(samples) == 1:
            poses[:, n] = samples[0, 1:4]
            velocities[:, n] = samples[0, 4:6]
            continue
        t = samples[:, 0]
        inside = (grid >= t[0] - 1e-6) & (grid <= t[-1] + 1e-6)
        heading = np.unwrap(samples[:, 3])
        for col, values in ((0, samples[:, 1]), (1, samples[:, 2]), (2, heading)):
            poses[inside, n, col] = np.interp(grid[inside], t, values)
        poses[inside, n, 2] = np.arctan2(np.sin(poses[inside, n, 2]), np.cos(poses[inside, n, 2]))
        for col in (0, 1):
            velocities[inside, n, col] = np.interp(grid[inside], t, samples[:, 4 + col])
    return {
        "tokens": np.array(tokens, dtype=str) if tokens else np.zeros(0, dtype="<U16"),
        "types": np.array([meta[t][0] for t in tokens], dtype="<U16"),
        "sizes": np.array([meta[t][1] for t in tokens]).reshape(-1, 3),
        "first_velocity": np.array([meta[t][2] for t in tokens]).reshape(-1, 2),
        "first_heading": np.array([meta[t][3] for t in tokens]),
        "times_s": grid,
        "poses": poses,
        "velocities": velocities,
    }


def build_metric_cache(road: RoadMap, route: list[int], frames: list[dict], current: int) -> dict:
    """The cache of the scene whose current frame is ``frames[current]`` (needs 10 frames after it)."""
    now = frames[current]
    ego = _pose(now)
    future = frames[current + 1 : current + 9]
    centre = ego[:2] + REAR_TO_CENTER * np.array([np.cos(ego[2]), np.sin(ego[2])])
    here = Point(*centre)
    drivable = {}
    for layer in LAYERS:
        objects = [(i, p) for i, p in road.layers[layer].items() if p.distance(here) <= MAP_RADIUS]
        drivable[layer] = {
            "ids": [str(i) for i, _ in objects],
            "polygons": [np.asarray(p.exterior.coords) for _, p in objects],
        }
    route_lanes = road.route_lane_ids(route)
    light_ids = [
        i
        for i, lane in road.lanes.items()
        if lane.connector and lane.light is not None and lane.polygon.distance(here) <= MAP_RADIUS
    ]
    red = np.zeros((9, len(light_ids)), dtype=bool)
    for k, frame in enumerate(frames[current : current + 9]):
        states = dict(frame["traffic_lights"])
        red[k] = [bool(states.get(i, False)) for i in light_ids]
    times = 0.5 * np.arange(11)
    past = frames[current - 3 : current + 1]
    t_now = now["timestamp"]
    return {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "token": now["token"],
        "log_name": now["log_name"],
        "map_name": now["map_location"],
        "timestamp_us": int(t_now),
        "ego_state": _ego_state(now),
        "human_trajectory": absolute_to_relative(np.stack([_pose(f) for f in future]), ego),
        "past_human_trajectory": {
            "states": np.stack([_ego_state(f) for f in past]),
            "times_s": np.array([(f["timestamp"] - t_now) / 1e6 for f in past]),
        },
        "observation": observed_objects(frames[current : current + 11], times),
        "drivable_map": drivable,
        "route_lane_ids": [str(i) for i in route_lanes],
        "centerline": _centerline(road, route, ego),
        "traffic_lights": {
            "ids": np.array(light_ids, dtype=np.int64),
            "polygons": [np.asarray(road.lanes[i].polygon.exterior.coords) for i in light_ids],
            "on_route": np.array([i in set(route_lanes) for i in light_ids], dtype=bool),
            "is_red": red,
            "is_red_10hz": red[np.arange(41) // 5],
        },
        "pdm_closed": None,
    }


def _centerline(road: RoadMap, route: list[int], ego: np.ndarray) -> np.ndarray:
    line = route_centerline(road, route, ego)
    return line.at(np.append(np.arange(0.0, line.length, 0.5), line.length))
