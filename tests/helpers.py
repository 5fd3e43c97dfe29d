"""Builders of small NAVSIM-format logs with known contents and stand-ins of navsim's classes, shared by the tests."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
from lightning.pytorch import Callback

import walt.navsim_agent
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


def walt_exe(name: str) -> str:
    """The path of the ``walt-*`` command ``name`` of this environment."""
    return shutil.which(name) or str(Path(sys.executable).parent / name)


def walt_train(root: Path, *args: str, process: bool = False, timeout: int = 600) -> subprocess.CompletedProcess:
    """Run ``walt-train stage=all <args> scale=tiny`` quietly in ``root`` (its store is ``root/walt-outputs``);
    a ``stage=`` in ``args`` runs that stage instead. Returns the finished command (its output). It runs in
    this process (``run_cli``), or with ``process`` in one of its own (a command that starts processes of
    its own from ``sys.argv``: Lightning's DDP launcher)."""
    quiet = ["world.progress=false", "world_model.progress=false", "data.progress=false"]
    args = ("stage=all", *args, "scale=tiny", *quiet, "trainer.enable_progress_bar=false")
    if process:
        cmd = [walt_exe("walt-train"), *args]
        out = subprocess.run(cmd, cwd=root, capture_output=True, text=True, timeout=timeout)
    else:
        out = run_cli(root, "walt-train", *args)
    assert out.returncode == 0, out.stderr[-3000:]
    return out


COMMAND_THREADS: int | None = None  # torch's threads in a fresh process, where conftest limits this one's


def run_cli(cwd: Path, app: str, *args: str) -> subprocess.CompletedProcess:
    """``app`` (a ``walt-*`` console script) run in this process on ``args`` from ``cwd``: its entry point's
    ``main()`` with ``sys.argv`` set, stdout and stderr captured, the exit code from its ``SystemExit``.

    For any command that needs no process of its own (one that is not killed or signalled, starts no DDP
    ranks, and whose test does not read what Lightning prints): a fresh interpreter spends 3-8 s importing
    torch, Lightning and Hydra before it starts, this process has them already. The command runs with a fresh
    process's torch threads (``COMMAND_THREADS``), so what it trains equals what the same command trains in
    a process of its own. A command leaves state a later one would see, so it is put back: Hydra's run
    config in ``HydraConfig`` (where ``${hydra:runtime.output_dir}`` of a later compose would resolve; Hydra
    clears only its ``GlobalHydra``), the loggers (the handlers a run configured closed), the environment,
    ``sys.path`` and the modules imported through an entry the command added to it (an external world model's
    module beside the command), the random generators a run seeds, torch's deterministic-algorithms switch
    and its thread count.
    ``HYDRA_FULL_ERROR`` is unset during the command, as in a user's shell. What a console script adds (its
    own interpreter, the installed script) is tested through ``subprocess`` elsewhere (``test_cli``)."""
    import contextlib
    import importlib.metadata
    import io
    import logging
    import random

    import torch

    (entry,) = importlib.metadata.entry_points(group="console_scripts", name=app)
    main = entry.load()

    def loggers() -> list[logging.Logger]:
        named = logging.Logger.manager.loggerDict.values()
        return [logging.getLogger(), *(lg for lg in named if isinstance(lg, logging.Logger))]

    from hydra.core.hydra_config import HydraConfig

    saved = {lg: (lg.handlers[:], lg.level, lg.propagate, lg.disabled) for lg in loggers()}
    hydra_cfg = HydraConfig.instance().cfg  # a run leaves its own behind: ${hydra:...} would resolve to it
    argv, cwd_before, env = sys.argv, os.getcwd(), dict(os.environ)
    path, modules = sys.path[:], set(sys.modules)
    rng = random.getstate(), np.random.get_state(), torch.random.get_rng_state()
    deterministic, threads = torch.are_deterministic_algorithms_enabled(), torch.get_num_threads()
    os.environ.pop("HYDRA_FULL_ERROR", None)
    out, err, code = io.StringIO(), io.StringIO(), 0
    try:
        sys.argv = [walt_exe(app), *args]
        torch.set_num_threads(COMMAND_THREADS or threads)
        os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                main()
            except SystemExit as stop:
                if isinstance(stop.code, str):
                    print(stop.code, file=sys.stderr)
                code = 1 if isinstance(stop.code, str) else int(stop.code or 0)
    finally:
        HydraConfig.instance().cfg = hydra_cfg
        random.setstate(rng[0])
        np.random.set_state(rng[1])
        torch.random.set_rng_state(rng[2])
        torch.use_deterministic_algorithms(deterministic)
        torch.set_num_threads(threads)
        sys.argv = argv
        added = tuple(str(Path(p).resolve()) + os.sep for p in sys.path if p not in path)
        sys.path[:] = path
        for name in set(sys.modules) - modules:
            if added and str(Path(getattr(sys.modules[name], "__file__", None) or "/").resolve()).startswith(added):
                del sys.modules[name]
        os.chdir(cwd_before)
        os.environ.clear()
        os.environ.update(env)
        for lg in loggers():
            kept, level, propagate, disabled = saved.get(lg, ([], logging.NOTSET, True, False))  # new: bare
            for handler in lg.handlers:
                if handler not in kept:
                    handler.close()
            lg.handlers[:], lg.propagate, lg.disabled = kept, propagate, disabled
            lg.setLevel(level)
    return subprocess.CompletedProcess([app, *args], code, out.getvalue(), err.getvalue())


STAND_INS = {
    "nuplan/planning/simulation/trajectory/trajectory_sampling.py": """
        class TrajectorySampling:
            def __init__(self, num_poses=None, time_horizon=None, interval_length=None):
                self.interval_length = interval_length
                self.time_horizon = time_horizon
                self.num_poses = num_poses if num_poses is not None else int(round(time_horizon / interval_length))
    """,
    "navsim/common/dataclasses.py": """
        from dataclasses import dataclass
        import numpy as np
        from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling

        @dataclass
        class Trajectory:
            poses: np.ndarray
            trajectory_sampling: TrajectorySampling = None

            def __post_init__(self):
                assert self.poses.ndim == 2 and self.poses.shape[1] == 3
                assert self.poses.shape[0] == self.trajectory_sampling.num_poses

        class SensorConfig:
            @classmethod
            def build_no_sensors(cls):
                return cls()
    """,
    "navsim/agents/abstract_agent.py": """
        class AbstractAgent:
            def __init__(self, trajectory_sampling, requires_scene=False):
                self.requires_scene = requires_scene
                self._trajectory_sampling = trajectory_sampling
    """,
}
V1_AGENT = """
    class AbstractAgent:
        def __init__(self, requires_scene=False):
            self.requires_scene = requires_scene
"""


def navsim_stand_ins(tmp_path: Path, v1: bool = False) -> Path:
    """A folder for PYTHONPATH with minimal stand-ins of navsim's and nuPlan's classes (v2 or v1.1 agent
    constructor) and walt/navsim_agent.py copied to navsim/agents/walt_navsim_agent.py, as the docs say."""
    root = tmp_path / ("navsim_v1" if v1 else "navsim_v2")
    files = dict(STAND_INS)
    if v1:
        files["navsim/agents/abstract_agent.py"] = V1_AGENT
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    for folder in {p.parent for p in root.rglob("*.py")} | {root / "nuplan" / "planning"}:
        while folder != root:
            (folder / "__init__.py").touch()
            folder = folder.parent
    shutil.copy(
        walt.navsim_agent.__file__, root / "navsim" / "agents" / "walt_navsim_agent.py"
    )  # as the README copies it
    return root


class KillDuring(Callback):
    """SIGKILL this process while ``task`` (a training task's class name) trains, after batch ``batch``
    of ``epoch``: a job killed in the middle of a stage, as ``kill -9`` or the OOM killer would."""

    observes_only = True  # it changes nothing a finished stage holds: not part of the stage's key

    def __init__(self, task: str, epoch: int = 1, batch: int = 0):
        self.task, self.epoch, self.batch = task, int(epoch), int(batch)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if type(pl_module).__name__ == self.task and trainer.current_epoch == self.epoch and batch_idx == self.batch:
            os.kill(os.getpid(), signal.SIGKILL)


class WarnOnce(Callback):
    """Send this process ``signal`` (a name: USR2) while ``task`` trains, after batch ``batch`` of ``epoch``,
    once: the run that does writes ``marker``, and a rerun that finds it sends nothing. SLURM's warning
    of a job's time limit (``--signal``), or of its preemption, as a submitit job receives it."""

    observes_only = True  # it changes nothing a finished stage holds: not part of the stage's key

    def __init__(self, task: str, marker: str, epoch: int = 1, batch: int = 0, signal: str = "USR2"):
        self.task, self.marker, self.epoch, self.batch, self.signal = task, Path(marker), int(epoch), int(batch), signal

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if type(pl_module).__name__ != self.task or (trainer.current_epoch, batch_idx) != (self.epoch, self.batch):
            return
        if not self.marker.exists():
            self.marker.write_text(f"{trainer.global_step}\n")
            os.kill(os.getpid(), getattr(signal, "SIG" + self.signal))


# progress bars off: the overrides every command-line test passes
QUIET = [
    "world.progress=false",
    "world_model.progress=false",
    "data.progress=false",
    "eval.progress=false",
    "trainer.enable_progress_bar=false",
]
UPSTREAM = ("world", "data", "index", "bev", "world_model", "tokens", "reference")  # the entries before Stage 1


def copy_upstream(source_root: Path, store: Path, stages: tuple[str, ...] = UPSTREAM) -> Path:
    """Copy ``stages``' entries of ``source_root``'s store into ``store``: a store of its own whose tests can add
    entries the shared store's tests must not see. Returns ``store``."""
    for stage in stages:
        if (source_root / "walt-outputs" / "store" / stage).exists():
            shutil.copytree(source_root / "walt-outputs" / "store" / stage, store / stage)
    return store


def copy_run_entries(run_dir: Path, source_store: Path, store: Path) -> Path:
    """Copy the entries of ``source_store`` that the finished run ``run_dir`` read or built (the paths its
    ``stages.json`` names) into ``store``, those it does not hold yet: a store of its own that starts where
    that run ended. Returns ``store``."""
    import re

    text = (run_dir / "stages.json").read_text()
    for stage, name in sorted(set(re.findall(re.escape(str(source_store)) + r"/(\w+)/([0-9a-f]{16})\b", text))):
        if not (store / stage / name).exists():
            shutil.copytree(source_store / stage / name, store / stage / name)
    return store
