"""Plans as files: ``{scene token: (8, 3) poses}`` (current rear-axle frame, 0.5 ... 4 s), as a pickle or
as the plans ``.npz`` that stage ``plan`` writes and navsim's environment reads (``walt.navsim_agent``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def load_predictions(path: str | Path) -> dict[str, np.ndarray]:
    """A ``{token: (8, 3) poses}`` pickle (restricted unpickler: builtins and numpy only) or a plans
    ``.npz`` (``save_plans_npz``), checked."""
    from walt.data.navsim.pickle_io import loads
    from walt.navsim_agent import PlansError

    path = Path(path)
    if path.suffix == ".npz":
        from walt.navsim_agent import load_plans

        return load_plans(str(path))
    if not path.is_file():
        raise PlansError(f"{path}: no such predictions file")
    try:
        obj = loads(path.read_bytes())
    except Exception as err:
        raise PlansError(f"{path}: cannot read predictions ({type(err).__name__}: {err})") from err
    if not isinstance(obj, dict):
        raise PlansError(f"{path}: predictions must be a dict {{token: (8, 3) poses}}, got {type(obj).__name__}")
    out = {}
    for token, poses in obj.items():
        try:
            poses = np.asarray(poses, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise PlansError(f"{path}: scene {token}: the poses are not numbers ({err})") from None
        if poses.shape != (8, 3):
            raise PlansError(f"{path}: scene {token}: expected (8, 3) poses, got shape {poses.shape}")
        if not np.isfinite(poses).all():
            raise PlansError(
                f"{path}: scene {token}: the poses are not finite ({int((~np.isfinite(poses)).sum())} values)"
            )
        out[str(token)] = poses
    return out


def save_plans_npz(plans: dict[str, np.ndarray], path: str | Path) -> Path:
    """The plans as navsim's environment reads them (``walt.navsim_agent.load_plans``): an ``.npz`` of
    ``tokens`` (N,) str and ``poses`` (N, 8, 3) float64, sorted by token, no pickle; written atomically."""
    from walt.utils.io import atomic_open

    tokens = sorted(plans)
    poses = np.stack([np.asarray(plans[t], dtype=np.float64) for t in tokens]) if tokens else np.zeros((0, 8, 3))
    if poses.shape[1:] != (8, 3) or not np.isfinite(poses).all():
        raise ValueError(f"{path}: plans must be finite (8, 3) poses, got {poses.shape[1:]}")
    with atomic_open(path) as f:
        np.savez(f, tokens=np.array(tokens, dtype=str), poses=poses)
    return Path(path)
