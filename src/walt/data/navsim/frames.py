"""Build OpenScene-format frame dicts, so anything that writes logs writes what navsim reads."""

from __future__ import annotations

import hashlib

import numpy as np

from walt.data.navsim.geometry import yaw_quaternion

COMMANDS = {"left": 0, "straight": 1, "right": 2, "unknown": 3}


def make_token(*parts: object, length: int = 16) -> str:
    """A deterministic hex token (navsim tokens are 16 hex chars; synthetic v2 ones 17)."""
    return hashlib.blake2b("/".join(map(str, parts)).encode(), digest_size=16).hexdigest()[:length]


def command_one_hot(command: str | int) -> np.ndarray:
    idx = COMMANDS[command] if isinstance(command, str) else int(command)
    out = np.zeros(4, dtype=np.int64)
    out[idx] = 1
    return out


def _transform(translation: np.ndarray, yaw: float) -> np.ndarray:
    m = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = translation
    return m


CAMERAS = ("CAM_F0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2", "CAM_B0")


def _calibration() -> dict[str, np.ndarray]:
    """One read-only identity calibration, shared by every camera entry (a log pickles it once)."""
    arrays = {
        "sensor2lidar_rotation": np.eye(3),
        "sensor2lidar_translation": np.zeros(3),
        "cam_intrinsic": np.eye(3),
        "distortion": np.zeros(5),
    }
    for a in arrays.values():
        a.flags.writeable = False
    return arrays


CALIBRATION = _calibration()


def camera_entries(log_name: str, token: str) -> dict[str, dict]:
    """``cams`` of a frame: navsim's eight cameras, each with its image path (``<log>/<camera>/<token>.jpg``)
    and calibration; navsim's ``Scene`` and ``AgentInput`` read these keys even when no sensor is loaded."""
    return {name: {"data_path": f"{log_name}/{name}/{token}.jpg", **CALIBRATION} for name in CAMERAS}


def make_frame(
    *,
    token: str,
    timestamp: int,
    log_name: str,
    pose: np.ndarray,
    dynamics: np.ndarray,
    command: str | int = "straight",
    roadblock_ids: list[str] | None = None,
    scene_token: str = "",
    map_location: str = "embedded",
    frame_idx: int = 0,
    traffic_lights: list[tuple[int, bool]] | None = None,
    anns: dict | None = None,
    sample_prev: str | None = None,
    sample_next: str | None = None,
) -> dict:
    """One 2 Hz key frame with the OpenScene keys (specs: navsim ``navsim_logs`` pickles).

    ``pose`` is the global rear-axle (x, y, heading); ``dynamics`` the body-frame (vx, vy, ax, ay).
    Cameras and LiDAR are not simulated: ``cams`` lists navsim's eight cameras with an identity
    calibration and image paths that no file backs, and ``lidar_path`` names no file.
    """
    x, y, yaw = (float(v) for v in pose)
    quat = yaw_quaternion(yaw)
    translation = np.array([x, y, 0.0])
    vx, vy, ax, ay = (float(v) for v in dynamics)
    can_bus = np.zeros(18)
    can_bus[0:3] = translation
    can_bus[3:7] = quat
    can_bus[7:9] = (ax, ay)
    can_bus[10:12] = (vx, vy)
    ego2global = _transform(translation, yaw)
    if anns is None:
        anns = {
            "gt_boxes": np.zeros((0, 7)),
            "gt_names": np.zeros((0,), dtype="<U16"),
            "gt_velocity_3d": np.zeros((0, 3)),
            "instance_tokens": [],
            "track_tokens": [],
        }
    return {
        "token": token,
        "frame_idx": int(frame_idx),
        "timestamp": int(timestamp),
        "log_name": log_name,
        "log_token": make_token("log", log_name),
        "scene_name": scene_token,
        "scene_token": scene_token,
        "map_location": map_location,
        "roadblock_ids": list(roadblock_ids) if roadblock_ids is not None else [],
        "vehicle_name": "walt",
        "can_bus": can_bus,
        "lidar_path": f"{log_name}/MergedPointCloud/{token}.pcd",
        "lidar2ego_translation": np.zeros(3),
        "lidar2ego_rotation": np.array([1.0, 0.0, 0.0, 0.0]),
        "ego2global_translation": translation,
        "ego2global_rotation": quat,
        "ego_dynamic_state": [vx, vy, ax, ay],
        "traffic_lights": list(traffic_lights or []),
        "driving_command": command_one_hot(command),
        "cams": camera_entries(log_name, token),
        "sample_prev": sample_prev,
        "sample_next": sample_next,
        "ego2global": ego2global,
        "lidar2ego": np.eye(4),
        "lidar2global": ego2global.copy(),
        "anns": anns,
    }


def toy_drive_frames(
    n_frames: int,
    log_name: str,
    seed: int = 0,
    t0_us: int = 1_600_000_000_000_000,
    with_route: bool = True,
) -> list[dict]:
    """A kinematic drive (smooth random speed and yaw rate, integrated at 10 Hz, logged at 2 Hz).

    No map and no other traffic: for tests and benchmarks of the log machinery, not for planning.
    """
    rng = np.random.default_rng(seed)
    sub = 5  # 10 Hz steps per 2 Hz frame
    steps = n_frames * sub
    dt = 0.1
    accel = np.repeat(rng.uniform(-1.5, 1.5, size=steps // 20 + 1), 20)[:steps]
    yaw_rate = np.repeat(rng.normal(0.0, 0.08, size=steps // 30 + 1), 30)[:steps]
    v = np.clip(rng.uniform(3.0, 12.0) + np.cumsum(accel) * dt, 0.0, 20.0)
    heading = rng.uniform(-np.pi, np.pi) + np.cumsum(yaw_rate * dt)
    x = rng.uniform(-500, 500) + np.cumsum(v * np.cos(heading) * dt)
    y = rng.uniform(-500, 500) + np.cumsum(v * np.sin(heading) * dt)
    a = np.gradient(v, dt)
    scene_token = make_token("scene", log_name)
    tokens = [make_token(log_name, i) for i in range(n_frames)]
    frames = []
    for i in range(n_frames):
        k = i * sub
        frames.append(
            make_frame(
                token=tokens[i],
                timestamp=t0_us + i * 500_000,
                log_name=log_name,
                pose=np.array([x[k], y[k], heading[k]]),
                dynamics=np.array([v[k], 0.0, a[k], v[k] * yaw_rate[k]]),
                command="straight",
                roadblock_ids=["rb_0"] if with_route else [],
                scene_token=scene_token,
                frame_idx=i,
                sample_prev=tokens[i - 1] if i > 0 else None,
                sample_next=tokens[i + 1] if i + 1 < n_frames else None,
            )
        )
    return frames
