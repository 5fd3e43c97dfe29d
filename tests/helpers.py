"""Builders of small NAVSIM-format logs with known contents, shared by the tests."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from walt.data.navsim import write_log
from walt.data.navsim.frames import make_frame, make_token, toy_drive_frames

T0 = 1_700_000_000_000_000


def frames_from_poses(poses, log_name="log_a", dynamics=None, commands=None, routes=None, timestamps=None):
    """One frame per global pose (x, y, heading); frame i gets dynamics (i, 10+i, 20+i, 30+i) by default."""
    poses = np.asarray(poses, dtype=float)
    n = len(poses)
    frames = []
    for i in range(n):
        frames.append(
            make_frame(
                token=make_token(log_name, i),
                timestamp=int(T0 + i * 500_000 if timestamps is None else timestamps[i]),
                log_name=log_name,
                pose=poses[i],
                dynamics=np.array([i, 10 + i, 20 + i, 30 + i], float) if dynamics is None else dynamics[i],
                command="straight" if commands is None else commands[i],
                roadblock_ids=["rb"] if routes is None or routes[i] else [],
                frame_idx=i,
            )
        )
    return frames


def straight_frames(n, log_name="log_a", speed=5.0, heading=0.3, origin=(100.0, -50.0)):
    """A drive along a straight line at constant speed (poses 0.5 s apart)."""
    s = speed * 0.5 * np.arange(n)
    poses = np.stack([origin[0] + s * np.cos(heading), origin[1] + s * np.sin(heading), np.full(n, heading)], 1)
    dyn = np.tile([speed, 0.0, 0.0, 0.0], (n, 1))
    return frames_from_poses(poses, log_name, dynamics=dyn)


def write_toy_logs(root: Path, split: str, names: list[str], n_frames: int = 40, seed: int = 0) -> list[Path]:
    out = []
    (root / split).mkdir(parents=True, exist_ok=True)
    for k, name in enumerate(names):
        path = root / split / f"{name}.pkl"
        write_log(path, toy_drive_frames(n_frames, name, seed=seed + k))
        out.append(path)
    return out


def walt_train(root: Path, *args: str, timeout: int = 600) -> None:
    """Run ``walt-train <args> stage=all scale=tiny`` quietly in ``root`` (its store is ``root/walt-outputs``)."""
    exe = shutil.which("walt-train") or str(Path(sys.executable).parent / "walt-train")
    quiet = ["world.progress=false", "world_model.progress=false", "data.progress=false"]
    cmd = [exe, *args, "stage=all", "scale=tiny", *quiet, "trainer.enable_progress_bar=false"]
    out = subprocess.run(cmd, cwd=root, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stderr[-3000:]
