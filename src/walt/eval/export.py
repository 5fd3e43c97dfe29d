"""NAVSIM submission export: ``{token: (8, 3) poses}`` -> navsim's submission pickle.

navsim's devkit (installed from its own repository, https://github.com/autonomousvision/navsim;
the PyPI package named ``navsim`` is an unrelated project) provides the ``Trajectory`` class the
submission server unpickles. Where the devkit is importable, :func:`write_submission` builds the
file directly; elsewhere, keep the plain predictions and convert them on a machine with the devkit:

    python -m walt.eval.export predictions.pkl submission.pkl --team-name ... --authors ... \\
        --email ... --institution ... --country ...
"""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

import numpy as np

from walt.eval.predictions import load_predictions
from walt.utils.io import atomic_write_pickle

INTERVAL_S, HORIZON_S = 0.5, 4.0


def devkit_available() -> bool:
    """True when navsim's devkit (not the unrelated PyPI ``navsim``) and nuPlan's sampling class import."""
    try:
        return (
            importlib.util.find_spec("navsim.common.dataclasses") is not None
            and importlib.util.find_spec("nuplan.planning.simulation.trajectory.trajectory_sampling") is not None
        )
    except (ImportError, ValueError):
        return False


def to_navsim_trajectories(predictions: dict[str, np.ndarray]) -> dict:
    """``{token: navsim Trajectory}`` (8 poses at 0.5 s, the current rear-axle frame)."""
    from navsim.common.dataclasses import Trajectory
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling

    sampling = TrajectorySampling(time_horizon=HORIZON_S, interval_length=INTERVAL_S)
    out = {}
    for token, poses in predictions.items():
        poses = np.asarray(poses, dtype=np.float32)
        if poses.shape != (8, 3):
            raise ValueError(f"scene {token}: a submission needs (8, 3) poses, got {poses.shape}")
        out[token] = Trajectory(poses, sampling)
    return out


def write_submission(
    predictions: dict[str, np.ndarray],
    path: str | Path,
    team_name: str,
    authors: list[str],
    email: str,
    institution: str,
    country: str,
    second_stage: dict[str, np.ndarray] | None = None,
) -> Path:
    """navsim's submission pickle (``run_create_submission_pickle.py``'s keys), written atomically."""
    if not devkit_available():
        raise ImportError(
            "navsim's devkit is not importable: install it from https://github.com/autonomousvision/navsim "
            "(not the PyPI package 'navsim'), or keep the plain predictions and convert them where it is"
        )
    submission = {
        "team_name": team_name,
        "authors": list(authors),
        "email": email,
        "institution": institution,
        "country / region": country,
        "first_stage_predictions": [to_navsim_trajectories(predictions)],
        "second_stage_predictions": [to_navsim_trajectories(second_stage or {})],
    }
    atomic_write_pickle(path, submission)
    return Path(path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="walt predictions -> navsim submission pickle")
    parser.add_argument("predictions", help="{token: (8, 3) poses} pickle (walt's predictions)")
    parser.add_argument("submission", help="output: navsim's submission pickle")
    parser.add_argument("--team-name", required=True)
    parser.add_argument("--authors", nargs="+", required=True)
    parser.add_argument("--email", required=True)
    parser.add_argument("--institution", required=True)
    parser.add_argument("--country", required=True)
    args = parser.parse_args(argv)
    out = write_submission(
        load_predictions(args.predictions),
        args.submission,
        args.team_name,
        args.authors,
        args.email,
        args.institution,
        args.country,
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
