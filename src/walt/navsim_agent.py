"""walt's plans inside navsim's own environment: an agent for ``run_pdm_score`` and a submission writer.

navsim's devkit (https://github.com/autonomousvision/navsim) pins its own Python (3.9), torch and
numpy, which walt cannot share. So walt hands its plans over as a plain file and this one module,
copied into navsim's environment, does the rest. It is written for Python 3.9 and imports only the
standard library and numpy at the top; navsim (and nuPlan's ``TrajectorySampling``, which navsim
installs) only where it is used; never walt, and torch only through navsim's ``AbstractAgent``.

The plans file (``walt.eval.predictions.save_plans_npz`` writes it): an ``.npz`` with ``tokens``
(N,) str and ``poses`` (N, 8, 3) float, the (x, y, heading) of 8 poses at 0.5 ... 4 s in the
scene's current rear-axle frame; numpy reads it without pickle, whatever its version.

- ``WaltPlansAgent(plans_path)``: an ``AbstractAgent`` with ``requires_scene=True`` that replays
  walt's plan of each scene by its token (``scene.scene_metadata.initial_token``, the token navsim
  iterates over, original and synthetic scenes alike), for navsim v1.1's and v2's
  ``run_pdm_score``; a token without a plan is an error naming the file and the token.
- ``python walt_navsim_agent.py config PLANS``: the agent's Hydra config (``agent=walt_plans``).
- ``python walt_navsim_agent.py submission PLANS OUT --version v1|v2 --team-name ...``: navsim's
  submission pickle, with the keys of its ``run_create_submission_pickle`` (v1.1: ``predictions``;
  v2: ``first_stage_predictions`` and ``second_stage_predictions``, ``--second-stage PLANS2``).
  navsim's own script refuses agents that read the scene (a submission must come from the sensors
  alone); walt's plans did, so this writes the same pickle from the plans directly.
- ``python walt_navsim_agent.py check PLANS``: read and check a plans file.
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys
import tempfile

import numpy as np

NUM_POSES, INTERVAL_S = 8, 0.5
AGENT_NAME = "walt_plans"
MODULE = "navsim.agents.walt_navsim_agent"  # where the README copies this file inside navsim


class PlansError(ValueError):
    """A plans file that cannot be used: names the file and what is wrong."""


def load_plans(path: str) -> dict[str, np.ndarray]:
    """``{token: (8, 3) float64 poses}`` from a plans ``.npz``, checked."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in ("tokens", "poses") if k in z.files}
    except (OSError, EOFError, ValueError) as err:
        raise PlansError(f"{path}: cannot read the plans file ({err})") from err
    if len(arrays) != 2:
        raise PlansError(f"{path}: a plans file needs the arrays 'tokens' and 'poses' (has {sorted(arrays)})")
    tokens, poses = arrays["tokens"], arrays["poses"]
    if tokens.ndim != 1 or tokens.dtype.kind not in "US":
        raise PlansError(f"{path}: 'tokens' must be a 1-D string array, got {tokens.dtype} {tokens.shape}")
    if poses.shape != (len(tokens), NUM_POSES, 3):
        raise PlansError(f"{path}: 'poses' must be ({len(tokens)}, {NUM_POSES}, 3), got {poses.shape}")
    bad = ~np.isfinite(poses).all(axis=(1, 2))
    if bad.any():
        raise PlansError(f"{path}: scene {tokens[bad][0]}: non-finite poses ({int(bad.sum())} scene(s))")
    plans = {}
    for k, token in enumerate(tokens.tolist()):  # (zip(strict=) is Python 3.10)
        if token in plans:
            raise PlansError(f"{path}: scene {token} has more than one plan")
        plans[token] = poses[k].astype(np.float64)
    return plans


def default_sampling():
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling

    return TrajectorySampling(time_horizon=NUM_POSES * INTERVAL_S, interval_length=INTERVAL_S)


def to_trajectories(plans: dict[str, np.ndarray]) -> dict:
    """``{token: navsim Trajectory}`` (float32 poses, 8 at 0.5 s)."""
    from navsim.common.dataclasses import Trajectory

    sampling = default_sampling()
    return {token: Trajectory(np.asarray(p, dtype=np.float32), sampling) for token, p in plans.items()}


def submission(
    plans: dict[str, np.ndarray],
    version: str,
    team_name: str,
    authors: str,
    email: str,
    institution: str,
    country: str,
    second_stage: dict[str, np.ndarray] | None = None,
) -> dict:
    """navsim's submission dict (the keys of ``run_create_submission_pickle`` of ``version``)."""
    meta = {
        "team_name": team_name,
        "authors": authors,
        "email": email,
        "institution": institution,
        "country / region": country,
    }
    empty = [k for k, v in meta.items() if not str(v).strip()]
    if empty:
        raise PlansError(f"submission metadata must not be empty: {', '.join(empty)}")
    if version == "v1":
        if second_stage:
            raise PlansError("navsim v1.1 submissions have one stage: drop --second-stage")
        return {**meta, "predictions": [to_trajectories(plans)]}
    if version == "v2":
        return {
            **meta,
            "first_stage_predictions": [to_trajectories(plans)],
            "second_stage_predictions": [to_trajectories(second_stage or {})],
        }
    raise PlansError(f"unknown submission version {version!r}; expected v1 or v2")


def write_pickle(obj, path: str) -> None:
    """Pickle ``obj`` to ``path`` atomically (a temporary file beside it, then a rename)."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=".pkl")
    try:
        with os.fdopen(fd, "wb") as f:
            pickle.dump(obj, f)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def agent_config(plans_path: str) -> str:
    """The agent's Hydra config for navsim (``navsim/planning/script/config/common/agent/walt_plans.yaml``)."""
    return (
        f"_target_: {MODULE}.WaltPlansAgent\n"
        "_convert_: 'all'\n"
        f"plans_path: {os.path.abspath(plans_path)}\n"
        "trajectory_sampling:\n"
        "  _target_: nuplan.planning.simulation.trajectory.trajectory_sampling.TrajectorySampling\n"
        "  _convert_: 'all'\n"
        f"  time_horizon: {NUM_POSES * INTERVAL_S:g}\n"
        f"  interval_length: {INTERVAL_S:g}\n"
    )


def _agent_class():
    """``WaltPlansAgent``, built on first use so that the converter never imports torch."""
    from navsim.agents.abstract_agent import AbstractAgent
    from navsim.common.dataclasses import SensorConfig, Trajectory

    class WaltPlansAgent(AbstractAgent):
        """Replays walt's plan of each scene by its token (``requires_scene=True``)."""

        def __init__(self, plans_path: str, trajectory_sampling=None):
            sampling = trajectory_sampling if trajectory_sampling is not None else default_sampling()
            try:  # navsim v2: AbstractAgent(trajectory_sampling, requires_scene)
                super().__init__(trajectory_sampling=sampling, requires_scene=True)
            except TypeError:  # navsim v1.1: AbstractAgent(requires_scene)
                super().__init__(requires_scene=True)
            self._trajectory_sampling = sampling
            self.plans_path = str(plans_path)
            self._plans: dict[str, np.ndarray] | None = None

        def name(self) -> str:
            return AGENT_NAME

        def initialize(self) -> None:
            self._plans = load_plans(self.plans_path)

        def get_sensor_config(self):
            return SensorConfig.build_no_sensors()

        def compute_trajectory(self, agent_input, scene=None):
            if scene is None:
                raise TypeError(
                    "WaltPlansAgent replays plans by scene token and needs the scene (requires_scene=True); "
                    "for a submission use: python walt_navsim_agent.py submission PLANS OUT ..."
                )
            if self._plans is None:
                self.initialize()
            token = scene.scene_metadata.initial_token
            if token not in self._plans:
                raise KeyError(f"{self.plans_path}: no plan for scene {token} ({len(self._plans)} plans in the file)")
            return Trajectory(self._plans[token].astype(np.float32), self._trajectory_sampling)

    WaltPlansAgent.__qualname__ = "WaltPlansAgent"  # pickled by name: found again through __getattr__
    return WaltPlansAgent


def __getattr__(name: str):
    if name == "WaltPlansAgent":
        cls = _agent_class()
        globals()[name] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="walt_navsim_agent.py",
        description="walt's plans in navsim's environment: the agent's config, a submission pickle, a check.",
        epilog="example: python walt_navsim_agent.py submission plans.npz submission.pkl --version v1 "
        "--team-name T --authors 'A B' --email a@b.c --institution I --country C",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    check = sub.add_parser("check", help="read and check a plans file")
    check.add_argument("plans")
    config = sub.add_parser("config", help="print the agent's Hydra config for navsim (agent=walt_plans)")
    config.add_argument("plans")
    make = sub.add_parser("submission", help="write navsim's submission pickle from a plans file")
    make.add_argument("plans")
    make.add_argument("out", help="the submission pickle to write")
    make.add_argument("--version", choices=["v1", "v2"], required=True, help="navsim v1.1 or v2 keys")
    make.add_argument("--second-stage", help="v2: plans of the second-stage (synthetic) scenes")
    for key in ("team-name", "authors", "email", "institution", "country"):
        make.add_argument(f"--{key}", required=True)
    args = parser.parse_args(argv)
    try:
        plans = load_plans(args.plans)
        if args.command == "check":
            print(f"{args.plans}: {len(plans)} plans of {NUM_POSES} poses")
        elif args.command == "config":
            sys.stdout.write(agent_config(args.plans))
        else:
            second = load_plans(args.second_stage) if args.second_stage else None
            obj = submission(
                plans, args.version, args.team_name, args.authors, args.email, args.institution, args.country, second
            )
            write_pickle(obj, args.out)
            print(f"wrote {args.out}: {len(plans)} first-stage plans ({args.version} keys)")
    except PlansError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except ImportError as err:
        print(f"error: {err.name or err} is not importable: run this inside navsim's environment", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
