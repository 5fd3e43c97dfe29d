"""NAVSIM submission export: ``{token: (8, 3) poses}`` -> navsim's submission pickle.

navsim's devkit (installed from its own repository, https://github.com/autonomousvision/navsim;
the PyPI package named ``navsim`` is an unrelated project) provides the ``Trajectory`` class the
submission server unpickles. Where the devkit is importable, :func:`write_submission` builds the
file directly; elsewhere, keep the plain predictions and convert them on a machine with the devkit:

    python -m walt.eval.export plans.npz submission.pkl --version v2 --team-name ... --authors ... \\
        --email ... --institution ... --country ...
"""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

import numpy as np

from walt.eval.predictions import load_predictions


def devkit_available() -> bool:
    """True when navsim's devkit (not the unrelated PyPI ``navsim``) and nuPlan's sampling class import."""
    try:
        return (
            importlib.util.find_spec("navsim.common.dataclasses") is not None
            and importlib.util.find_spec("nuplan.planning.simulation.trajectory.trajectory_sampling") is not None
        )
    except (ImportError, ValueError):
        return False


def write_submission(
    predictions: dict[str, np.ndarray],
    path: str | Path,
    version: str,
    team_name: str,
    authors: list[str],
    email: str,
    institution: str,
    country: str,
    second_stage: dict[str, np.ndarray] | None = None,
) -> Path:
    """navsim's submission pickle with the keys of its ``run_create_submission_pickle`` of ``version``
    (``v1``: ``predictions``; ``v2``: ``first_stage_predictions``, ``second_stage_predictions``), written
    atomically; the same code as ``walt.navsim_agent``'s ``submission`` command in navsim's environment."""
    from walt import navsim_agent

    if not devkit_available():
        raise ImportError(
            "navsim's devkit is not importable: install it from https://github.com/autonomousvision/navsim "
            "(not the PyPI package 'navsim'), or convert the plans in navsim's environment "
            "(python -m navsim.agents.walt_navsim_agent submission ...; docs/evaluation.md)"
        )
    sub = navsim_agent.submission(
        predictions, version, team_name, ", ".join(authors), email, institution, country, second_stage
    )
    navsim_agent.write_pickle(sub, str(path))
    return Path(path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="walt plans -> navsim submission pickle (needs navsim's devkit)")
    parser.add_argument("predictions", help="plans: a plans .npz or a {token: (8, 3) poses} pickle")
    parser.add_argument("submission", help="output: navsim's submission pickle")
    parser.add_argument("--version", choices=["v1", "v2"], required=True, help="navsim v1.1 or v2 keys")
    parser.add_argument("--team-name", required=True)
    parser.add_argument("--authors", nargs="+", required=True)
    parser.add_argument("--email", required=True)
    parser.add_argument("--institution", required=True)
    parser.add_argument("--country", required=True)
    args = parser.parse_args(argv)
    try:
        out = write_submission(
            load_predictions(args.predictions),
            args.submission,
            args.version,
            args.team_name,
            args.authors,
            args.email,
            args.institution,
            args.country,
        )
    except (ImportError, ValueError) as err:
        parser.exit(2, f"walt.eval.export: error: {err}\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
