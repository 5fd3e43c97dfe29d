"""Render scenes of a generated world to PNG: map layers, vehicles, lights, ego history and future."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from walt.data.behavior import class_name
from walt.data.navsim import read_log
from walt.data.navsim.geometry import absolute_to_relative, quaternion_yaw
from walt.data.synth.roadmap import RoadMap
from walt.vehicle import LENGTH, REAR_TO_CENTER, WIDTH

COMMANDS = ("left", "straight", "right", "unknown")
VIEW = (-30.0, 60.0, -40.0, 40.0)  # x (behind, ahead), y (right, left) in metres, ego frame


def _pose(frame):
    return np.array([*frame["ego2global_translation"][:2], quaternion_yaw(frame["ego2global_rotation"])])


def _to_ego(points: np.ndarray, ego: np.ndarray) -> np.ndarray:
    rel = absolute_to_relative(np.column_stack([points, np.zeros(len(points))]), ego)
    return rel[:, :2]


def _box(x, y, yaw, length, width):
    c, s = np.cos(yaw), np.sin(yaw)
    f, left = np.array([c, s]), np.array([-s, c])
    return np.array(
        [
            [x, y] + sx * length / 2 * f + sy * width / 2 * left
            for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1), (1, 1))
        ]
    )


def render_scene(frames: list[dict], current: int, road: RoadMap, path: str | Path, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    now = frames[current]
    ego = _pose(now)
    fig, ax = plt.subplots(figsize=(6, 6.6))
    plot = lambda pts, **kw: ax.plot(pts[:, 1], pts[:, 0], **kw)  # noqa: E731  (x forward = up, y left = left)
    fill = lambda pts, **kw: ax.fill(pts[:, 1], pts[:, 0], **kw)  # noqa: E731
    for poly in road.layers["ROADBLOCK"].values():
        fill(_to_ego(np.asarray(poly.exterior.coords), ego), color="#c9c9c9", lw=0)
    for poly in road.layers["INTERSECTION"].values():
        fill(_to_ego(np.asarray(poly.exterior.coords), ego), color="#dedede", lw=0)
    for lane in road.lanes.values():
        if not lane.connector:
            for b in (lane.left_boundary, lane.right_boundary):
                plot(_to_ego(b, ego), color="white", lw=0.6)
    red = dict(now["traffic_lights"])
    for lane_id, is_red in red.items():
        lane = road.lanes[lane_id]
        plot(_to_ego(lane.centerline.points, ego), color="#d62728" if is_red else "#2ca02c", lw=1.2, alpha=0.8)
    for k in range(max(current - 3, 0), current + 1):
        frame = frames[k]
        alpha = 1.0 if k == current else 0.25
        f_pose = _pose(frame)
        for box in frame["anns"]["gt_boxes"]:
            glob = np.array(
                [
                    *(
                        f_pose[:2]
                        + np.array([[np.cos(f_pose[2]), -np.sin(f_pose[2])], [np.sin(f_pose[2]), np.cos(f_pose[2])]])
                        @ box[:2]
                    ),
                    f_pose[2] + box[6],
                ]
            )
            rel = absolute_to_relative(glob[None], ego)[0]
            fill(_box(rel[0], rel[1], rel[2], box[3], box[4]), color="#1f77b4", alpha=alpha, lw=0)
    hist = absolute_to_relative(np.stack([_pose(f) for f in frames[current - 3 : current + 1]]), ego)
    fut = absolute_to_relative(np.stack([_pose(f) for f in frames[current + 1 : current + 9]]), ego)
    fill(_box(REAR_TO_CENTER, 0.0, 0.0, LENGTH, WIDTH), color="#ff7f0e", lw=0)
    plot(hist[:, :2], color="#ff7f0e", marker="o", ms=3, lw=1)
    plot(np.vstack([[0, 0], fut[:, :2]]), color="#9467bd", marker=".", ms=5, lw=1.5)
    walt = now.get("walt", {})
    command = COMMANDS[int(np.argmax(now["driving_command"]))]
    label = class_name(walt["behavior"]) if "behavior" in walt else "?"
    tags = [t for t in ("braking", "curve") if walt.get(t)]
    ax.set_title(
        f"{title}\ncommand {command} | {label}{' ' + '+'.join(tags) if tags else ''} | "
        f"{walt.get('template', '')}{' (twin)' if walt.get('twin') else ''}\n{walt.get('cause', '')}",
        fontsize=8,
    )
    ax.set_xlim(VIEW[3], VIEW[2])
    ax.set_ylim(VIEW[0], VIEW[1])
    ax.set_aspect("equal")
    ax.set_xlabel("y [m] (left +)")
    ax.set_ylabel("x [m] (forward)")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def render_world(root: str | Path, out_dir: str | Path, n: int, split: str = "val", seed: int = 0) -> list[Path]:
    """PNG previews of ``n`` scenes of ``split``, one per log, logs picked evenly."""
    root, out_dir = Path(root), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    logs = sorted((root / "navsim_logs" / split).glob("*.pkl"))
    if not logs:
        raise FileNotFoundError(f"no logs in {root / 'navsim_logs' / split}")
    rng = np.random.default_rng(seed)
    picks = [logs[i] for i in np.linspace(0, len(logs) - 1, min(n, len(logs))).astype(int)]
    out = []
    for log in picks:
        frames = read_log(log)
        road = RoadMap.load(root / "maps" / f"{log.stem}.json")
        current = 3 + int(rng.integers(len(frames) - 13))
        path = out_dir / f"{log.stem}_{frames[current]['token']}.png"
        render_scene(frames, current, road, path, title=f"{log.stem} / {frames[current]['token']}")
        out.append(path)
    return out
