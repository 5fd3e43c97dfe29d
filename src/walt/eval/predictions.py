"""Plans as files: ``{scene token: (8, 3) poses}`` pickles (current rear-axle frame, 0.5 ... 4 s)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def load_predictions(path: str | Path) -> dict[str, np.ndarray]:
    """A ``{token: (8, 3) poses}`` pickle, checked (restricted unpickler: builtins and numpy only)."""
    from walt.data.navsim.pickle_io import loads

    path = Path(path)
    try:
        obj = loads(path.read_bytes())
    except Exception as err:
        raise ValueError(f"{path}: cannot read predictions ({type(err).__name__}: {err})") from err
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: predictions must be a dict {{token: (8, 3) poses}}, got {type(obj).__name__}")
    out = {}
    for token, poses in obj.items():
        poses = np.asarray(poses, dtype=np.float64)
        if poses.shape != (8, 3) or not np.isfinite(poses).all():
            raise ValueError(f"{path}: scene {token}: expected finite (8, 3) poses, got shape {poses.shape}")
        out[str(token)] = poses
    return out
