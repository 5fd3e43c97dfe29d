"""Turn a simulated episode into a NAVSIM-format log: 2 Hz OpenScene frames in the global frame."""

from __future__ import annotations

import numpy as np

from walt.data.navsim.frames import command_one_hot, make_frame, make_token
from walt.data.synth.polyline import Polyline
from walt.data.synth.roadmap import RoadMap
from walt.data.synth.simulate import DT, Episode, Trace

T0_US = 1_650_000_000_000_000
ANNOTATION_RANGE = 100.0  # metres: boxes further from the ego are not annotated
BOX_HEIGHT = 1.6
COMMAND_LOOKAHEAD, COMMAND_LATERAL = 20.0, 2.0  # OpenScene's driving-command rule


def start_lane(road: RoadMap, route: list[int], pose: np.ndarray) -> int:
    """The on-route lane under the rear axle with the smallest heading error (else the nearest)."""
    on_route = set(road.route_lane_ids(route))
    here = [lane for lane in road.lanes_at(pose[:2]) if lane in on_route]
    candidates = here or list(on_route)
    best, key = None, None
    for lane in candidates:
        s, lat = road.lanes[lane].centerline.project(pose[:2])
        err = abs(
            np.arctan2(
                np.sin(road.lanes[lane].centerline.at(s)[2] - pose[2]),
                np.cos(road.lanes[lane].centerline.at(s)[2] - pose[2]),
            )
        )
        k = (err, abs(float(lat))) if here else (abs(float(lat)), err)
        if key is None or k < key:
            best, key = lane, k
    return best


def route_centerline(road: RoadMap, route: list[int], pose: np.ndarray) -> Polyline:
    return road.path(road.route_centerline(start_lane(road, route, pose), route))


def driving_command(road: RoadMap, route: list[int], pose: np.ndarray) -> np.ndarray:
    """(left, straight, right, unknown) one-hot: the route centerline's pose 20 m ahead, seen from here."""
    line = route_centerline(road, route, pose)
    s = float(line.project(pose[:2])[0])
    near, far = line.at(s), line.at(s + COMMAND_LOOKAHEAD)
    d = far[:2] - near[:2]
    y = -np.sin(near[2]) * d[0] + np.cos(near[2]) * d[1]
    return command_one_hot("left" if y >= COMMAND_LATERAL else "right" if y <= -COMMAND_LATERAL else "straight")


def _to_global(xy: np.ndarray, transform: np.ndarray) -> np.ndarray:
    c, s = np.cos(transform[2]), np.sin(transform[2])
    return xy @ np.array([[c, -s], [s, c]]).T + transform[:2]


def episode_frames(
    ep: Episode,
    trace: Trace,
    t0_first: float,
    n_scenes: int,
    log_name: str,
    token_key: tuple,
    transform: np.ndarray,
    labels: list[dict],
) -> list[dict]:
    """Frames ``t0_first - 1.5 ... t0_first + 0.5 (n_scenes - 1) + 5`` s; ``labels`` for each scene."""
    n_frames = n_scenes + 13
    times = t0_first - 1.5 + 0.5 * np.arange(n_frames)
    steps = np.round(times / DT).astype(int)
    tokens = [make_token(*token_key, k) for k in range(n_frames)]
    track_tokens = [make_token(*token_key, "track", a.token) for a in ep.agents]
    lengths = np.array([a.length for a in ep.agents])
    widths = np.array([a.width for a in ep.agents])
    route_ids = [str(rb) for rb in ep.ego.route]
    lights = [lane.id for lane in ep.road.lanes.values() if lane.connector and lane.light is not None]
    frames = []
    for k, (t, i) in enumerate(zip(times, steps, strict=True)):
        x, y, h, v, a, _, yaw_rate = trace.ego[i]
        pose_local = np.array([x, y, h])
        xy = _to_global(np.array([[x, y]]), transform)[0]
        heading = float(h + transform[2])
        rel = trace.agent_pose[i, :, :2] - np.array([x, y])
        near = np.linalg.norm(rel, axis=1) <= ANNOTATION_RANGE if len(ep.agents) else np.zeros(0, bool)
        c, s = np.cos(h), np.sin(h)
        ego_xy = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], -1)[near]
        yaw = trace.agent_pose[i, near, 2] - h
        speed = trace.agent_v[i, near]
        vel_global = np.stack(
            [speed * np.cos(trace.agent_pose[i, near, 2]), speed * np.sin(trace.agent_pose[i, near, 2])], -1
        )
        vel = np.stack([c * vel_global[:, 0] + s * vel_global[:, 1], -s * vel_global[:, 0] + c * vel_global[:, 1]], -1)
        n = int(near.sum())
        boxes = np.zeros((n, 7))
        boxes[:, 0:2] = ego_xy
        boxes[:, 2] = BOX_HEIGHT / 2
        boxes[:, 3], boxes[:, 4], boxes[:, 5] = lengths[near], widths[near], BOX_HEIGHT
        boxes[:, 6] = yaw
        tracks = [track_tokens[j] for j in np.flatnonzero(near)]
        anns = {
            "gt_boxes": boxes,
            "gt_names": np.array(["vehicle"] * n, dtype="<U16"),
            "gt_velocity_3d": np.concatenate([vel, np.zeros((n, 1))], axis=1),
            "instance_tokens": [make_token(tok, k) for tok in tracks],
            "track_tokens": tracks,
        }
        frame = make_frame(
            token=tokens[k],
            timestamp=T0_US + int(round(t * 1e6)),
            log_name=log_name,
            pose=np.array([xy[0], xy[1], heading]),
            dynamics=np.array([v, 0.0, a, v * yaw_rate]),
            command=int(np.argmax(driving_command(ep.road, ep.ego.route, pose_local))),
            roadblock_ids=route_ids,
            scene_token=make_token(*token_key, "scene"),
            map_location=log_name,
            frame_idx=k,
            traffic_lights=[(int(lane), ep.road.light_state(lane, float(t)) == "red") for lane in lights],
            anns=anns,
            sample_prev=tokens[k - 1] if k else None,
            sample_next=tokens[k + 1] if k + 1 < n_frames else None,
        )
        scene = k - 3
        if 0 <= scene < n_scenes:
            frame["walt"] = {**labels[scene], "template": ep.template, "twin": ep.twin, "cause": ep.cause}
        frames.append(frame)
    return frames
