"""The stage store: ``<root>/<stage>/<hash>/``, one immutable folder per distinct stage config.

A stage output is keyed by the hash of exactly the config that determines it and of the hashes
of the stage outputs it consumes, so every run, variant and seed that needs the same output
shares one copy. A folder is built under ``<hash>.partial/`` (kept across interruptions, so a
stage can resume from what it already wrote) and renamed to ``<hash>/`` only once complete, with
``stage.json`` recording what made it (``StageEntry.ensure``). An exclusive lock keeps two processes
from building the same entry at once: the one that waited says which process holds the lock and
reuses the entry the other built. A filesystem that refuses file locks (Lustre mounted without
``flock``, some FUSE and SMB mounts) stops the command with :class:`StoreLockError`, never with two
writers.

A key names a path inside the store relative to it (``<paths.store>/world/<hash>/...``, see
:func:`store_relative`): an entry is named by its hash, so where the store lives decides nothing a stage
makes, and a store that is moved, or mounted at another path on another node, keeps every key.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import shutil
import socket
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

from walt import __version__
from walt.utils.config import ConfigError
from walt.utils.hashing import canonical_json, config_hash
from walt.utils.io import atomic_write_json

log = logging.getLogger(__name__)
MANIFEST = "stage.json"
# The files a stage entry may hold, named once: every reader goes through StageEntry's accessors.
METRICS = "metrics.json"  # what the stage measured (every stage that trains or scores)
CHECKPOINTS = "checkpoints"  # Lightning checkpoints of a training stage
LAST_CHECKPOINT = "last"  # <CHECKPOINTS>/last.ckpt: the last epoch end or step saved (resumed from)
BEST_CHECKPOINT = "best"  # <CHECKPOINTS>/best.ckpt: the selected epoch, where a stage selects
PREDICTIONS = "predictions"  # <PREDICTIONS>/<split>.pkl: {scene token: (8, 3) poses}
EXPORTS = {"tokenizer": "tokenizer.pt", "world_model": "encoder.pt"}  # the frozen module a stage exports
SCENES = "scenes.csv"  # eval: one row of sub-scores per scored scene
SUMMARY = "summary.json"  # eval: the means over the scored scenes
LOGS = "logs.json"  # a training stage: the folders its logger wrote the curves to (walt.stages.fit.link_logs)
STORE_IN_KEY = "<paths.store>"  # how a key writes the store's own folder (store_relative)


RANK_VARIABLES = ("RANK", "LOCAL_RANK", "NODE_RANK", "SLURM_PROCID")  # torchrun, Lightning's launcher, SLURM


def secondary_rank() -> bool:
    """True in a DDP process other than global rank 0 that its launcher started with the same command
    (Lightning's ``ddp`` launcher, torchrun, the tasks of a SLURM job); such a process never builds or
    finalises an entry: it takes part in a training stage's fit and waits for rank 0's other entries."""
    return any(int(os.environ.get(k, "0") or 0) > 0 for k in RANK_VARIABLES)


RANK0 = ".rank0.json"  # in <hash>.partial/ while rank 0 of a DDP job builds a training entry: which job


def job_identity() -> dict[str, Any]:
    """What the ranks of one DDP job share and other jobs do not: the SLURM job step (and its requeue
    count), torchrun's run and rendezvous address, or a local submitit job; and this process's host and
    PID (Lightning's own ``ddp`` launcher starts the other ranks as this process's children)."""
    env = os.environ
    if "SLURM_JOB_ID" in env:
        job = f"slurm:{env['SLURM_JOB_ID']}.{env.get('SLURM_STEP_ID', '')}/{env.get('SLURM_RESTART_COUNT', '0')}"
    elif "TORCHELASTIC_RUN_ID" in env:
        job = f"torchrun:{env['TORCHELASTIC_RUN_ID']}@{env.get('MASTER_ADDR')}:{env.get('MASTER_PORT')}"
    elif "SUBMITIT_LOCAL_JOB_ID" in env:
        job = f"submitit:{env['SUBMITIT_LOCAL_JOB_ID']}"
    else:
        job = None
    return {"job": job, "host": socket.gethostname(), "pid": os.getpid()}


def same_job(rank0: Mapping[str, Any], mine: Mapping[str, Any]) -> bool:
    """Whether ``rank0`` (a ``job_identity`` that rank 0 wrote) is rank 0 of this process's job."""
    if rank0.get("job") is not None:
        return rank0["job"] == mine.get("job")
    return bool(rank0) and rank0.get("host") == mine.get("host") and rank0.get("pid") == os.getppid()


def store_relative(value: Any, roots: tuple[str, ...]) -> Any:
    """``value`` (a key: plain dicts, lists and leaves) with every string that is a path in the store (one
    of ``roots``, the store's folder as given and resolved) written from ``STORE_IN_KEY`` instead: the
    embedded world's logs, ``<store>/world/<hash>/navsim_logs/train``, are keyed by the world's hash."""
    if isinstance(value, dict):
        return {k: store_relative(v, roots) for k, v in value.items()}
    if isinstance(value, list):
        return [store_relative(v, roots) for v in value]
    if isinstance(value, str):
        for root in roots:
            if value == root or value.startswith(root + os.sep):
                return STORE_IN_KEY + value[len(root) :]
    return value


class StageEntry:
    """One keyed output folder of a stage."""

    def __init__(self, root: Path, stage: str, config: Any, inputs: Mapping[str, str], roots: tuple[str, ...]):
        self.stage = stage
        self.config = store_relative(json.loads(canonical_json(config)), roots)
        self.inputs = dict(sorted(inputs.items()))
        self.hash = config_hash({"stage": stage, "config": self.config, "inputs": self.inputs})
        self.path = root / stage / self.hash
        self.partial_path = root / stage / f"{self.hash}.partial"
        self._lock_path = root / stage / f"{self.hash}.lock"

    def is_complete(self) -> bool:
        return (self.path / MANIFEST).is_file()

    def manifest(self) -> dict:
        with open(self.path / MANIFEST) as f:
            return json.load(f)

    # ---------------------------------------------------------------- the files of an entry

    def file(self, name: str) -> Path:
        """``<entry>/<name>`` (a file the stage writes, e.g. ``tokenizer.pt``, ``scenes.csv``)."""
        return self.path / name

    @property
    def checkpoint(self) -> Path:
        """The last Lightning checkpoint of a training stage."""
        return self.path / CHECKPOINTS / f"{LAST_CHECKPOINT}.ckpt"

    @property
    def export(self) -> Path:
        """The frozen module the stage exports (Stage 1's tokenizer, the world model's encoder)."""
        if self.stage not in EXPORTS:
            raise ValueError(f"stage {self.stage!r} exports no frozen module (only {', '.join(EXPORTS)})")
        return self.path / EXPORTS[self.stage]

    @property
    def scenes(self) -> Path:
        return self.path / SCENES

    def summary(self) -> dict:
        return json.loads((self.path / SUMMARY).read_text())

    def predictions(self, split: str) -> Path:
        return self.path / PREDICTIONS / f"{split}.pkl"

    def metrics(self) -> dict:
        path = self.path / METRICS
        if not path.is_file():
            raise FileNotFoundError(f"{path} is missing: the {self.stage} entry {self.hash} is incomplete")
        return json.loads(path.read_text())

    def ensure(self, make: Callable[[Path], object], restart: bool = False, collective: bool = False) -> StageEntry:
        """Build the entry with ``make(work)`` unless it is complete; returns the entry.

        ``work`` is ``<hash>.partial/``: it keeps what an interrupted earlier build wrote
        (``restart=True`` clears it), and becomes ``self.path`` with its manifest once ``make`` returns;
        on an exception it is left in place for the next attempt (removed if ``make`` wrote nothing).
        Builds of one entry take turns under an exclusive lock (a waiting run says which process holds
        it), and a run that waited while another built the entry reuses that entry.

        In a DDP job only global rank 0 builds and finalises. A ``collective`` build (a training stage's
        fit, in which every rank takes part) is joined by this job's other ranks once rank 0 has taken
        the lock and said so (``RANK0``, naming its job); they wait instead where rank 0 finds the entry
        built by another job, or waits for one that builds it. Any other build is rank 0's alone, and
        the other ranks wait until the entry is complete.
        """
        if self.is_complete():
            return self
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if secondary_rank():
            if collective and self._rank0_of_this_job_builds():
                make(self.partial_path)
            return self.wait_until_complete()  # what runs next reads the entry rank 0 finalises
        with self._locked():
            if self.is_complete():
                log.info("%s was built by another run while this one waited: reusing it", self.path)
                return self
            if restart and self.partial_path.exists():
                shutil.rmtree(self.partial_path)
            self.partial_path.mkdir(exist_ok=True)
            rank0 = self.partial_path / RANK0
            if collective:
                atomic_write_json(rank0, job_identity())
            started = time.time()
            try:
                make(self.partial_path)
            except BaseException:
                rank0.unlink(missing_ok=True)
                with contextlib.suppress(OSError):  # nothing to resume from: leave no folder behind
                    self.partial_path.rmdir()
                raise
            rank0.unlink(missing_ok=True)
            atomic_write_json(
                self.partial_path / MANIFEST,
                {
                    "stage": self.stage,
                    "hash": self.hash,
                    "config": self.config,
                    "inputs": self.inputs,
                    "walt_version": __version__,
                    "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                    "build_seconds": round(time.time() - started, 3),
                },
            )
            if self.path.exists():  # an incomplete leftover without manifest
                shutil.rmtree(self.path)
            os.replace(self.partial_path, self.path)
        return self

    def _rank0_of_this_job_builds(self, poll: float = 0.5) -> bool:
        """On a DDP rank other than 0: wait until rank 0 of this job has begun building the entry (True:
        join its fit) or the entry is complete (False: built by rank 0 or by another job)."""
        log.info("%s: waiting for rank 0 to build it (this rank joins its fit) or to find it built", self.path)
        mine = job_identity()
        while not self.is_complete():
            try:
                theirs = json.loads((self.partial_path / RANK0).read_text())
            except (OSError, ValueError):
                theirs = {}
            if same_job(theirs, mine):
                return True
            time.sleep(poll)
        return False

    def wait_until_complete(self, poll: float = 1.0) -> StageEntry:
        """Wait for another process (rank 0 of this DDP job) to finish building the entry."""
        if not self.is_complete():
            log.info("%s: rank 0 builds it; this rank waits", self.path)
        while not self.is_complete():  # rank 0 failing ends the job (torchrun, srun), and with it this wait
            time.sleep(poll)
        return self

    def reopen(self, prepare: Callable[[Path], object] | None = None) -> Path:
        """Put a complete entry back under construction (``<hash>.partial/``, without its manifest), so
        that the next ``ensure`` resumes building it from what it holds, and run ``prepare(partial)`` on
        what is there (a repair), both under the entry's lock; returns that folder."""
        with self._locked():
            if self.is_complete():
                if self.partial_path.exists():
                    shutil.rmtree(self.partial_path)
                os.replace(self.path, self.partial_path)
                (self.partial_path / MANIFEST).unlink()
                log.info("%s is rebuilt from %s", self.path, self.partial_path)
            if prepare is not None and self.partial_path.is_dir():
                prepare(self.partial_path)
        return self.partial_path

    def _locked(self) -> contextlib.AbstractContextManager[None]:
        return hold_lock(self._lock_path, self.path)


class StoreLockError(ConfigError):
    """The filesystem of a stage store (or a token store) refuses the file locks that keep two writers apart."""


MOUNTS = "/proc/mounts"  # the mount table (Linux)


def mount_of(path: str | Path, mounts: str | None = None) -> tuple[str, str]:
    """``(mount point, filesystem type)`` of the mount holding ``path`` (the longest mount point that
    contains it) in the mount table ``mounts`` (default :data:`MOUNTS`); ``("?", "unknown")`` where it
    cannot be read."""
    target = os.path.realpath(path)
    best = ("?", "unknown")
    try:
        lines = Path(mounts or MOUNTS).read_text().splitlines()
    except OSError:
        return best
    for line in lines:
        fields = line.split()
        if len(fields) < 3:
            continue
        point = fields[1].replace("\\040", " ")
        inside = target == point or target.startswith(point.rstrip("/") + "/")
        if inside and (best[0] == "?" or len(point) > len(best[0])):
            best = (point, fields[2])
    return best


def _flock(lock, mode: int, lock_path: Path) -> None:
    """``fcntl.flock``; a filesystem that cannot lock is a :class:`StoreLockError` naming the fix
    (``BlockingIOError``, a lock held by another process, passes through)."""
    try:
        fcntl.flock(lock, mode)
    except BlockingIOError:
        raise
    except OSError as err:
        point, fstype = mount_of(lock_path.parent)
        raise StoreLockError(
            f"{lock_path}: the store's filesystem ({fstype} at {point}) refuses file locks ({err.strerror or err}), "
            "which keep two jobs from building one entry: set paths.store (or the token store) to a folder on a "
            "filesystem with locks (a local disk, NFSv4), or remount it with locks (Lustre: the mount option flock)"
        ) from err


@contextlib.contextmanager
def hold_lock(lock_path: Path, subject: Path) -> Iterator[None]:
    """Hold the exclusive lock ``lock_path`` (which records its holder) while ``subject`` is built or
    changed; while another process holds it, say who and since when, then wait."""
    with open(lock_path, "a+") as lock:
        try:
            _flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB, lock_path)
        except BlockingIOError:
            lock.seek(0)
            log.warning("%s is being built by %s: waiting for it", subject, describe_holder(lock.read()))
            _flock(lock, fcntl.LOCK_EX, lock_path)
        lock.seek(0)
        lock.truncate()
        holder = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        lock.write(json.dumps(holder | {"command": " ".join(sys.argv)}))
        lock.flush()
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def lock_is_held(lock_path: Path) -> bool:
    """Whether another process holds the exclusive lock ``lock_path`` now (``hold_lock``)."""
    try:
        with open(lock_path) as lock:
            try:
                fcntl.flock(lock, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(lock, fcntl.LOCK_UN)
            return False
    except FileNotFoundError:
        return False


def describe_holder(record: str) -> str:
    """Who holds a lock, from what its holder wrote into the lock file."""
    try:
        h = json.loads(record)
    except json.JSONDecodeError:
        return "another process"
    text = f"PID {h['pid']} on {h['host']} since {h['since']} ({h.get('command', '?')})"
    if h["host"] == socket.gethostname():
        try:
            os.kill(int(h["pid"]), 0)
        except ProcessLookupError:
            text += "; that process has exited, so a process it started still holds the lock (ps -ef to find it)"
        except PermissionError:
            pass
    return text


class StageStore:
    """Keyed stage outputs under ``root``."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root).expanduser().resolve()
        given = os.path.expanduser(os.fspath(root))  # a config's paths are the store as given (maybe relative)
        forms = (os.path.normpath(given), os.path.abspath(given), str(self.root))
        self.roots = tuple(dict.fromkeys(p.rstrip(os.sep) for p in forms))

    def entry(self, stage: str, config: Any, inputs: Mapping[str, str] | None = None) -> StageEntry:
        return StageEntry(self.root, stage, config, inputs or {}, self.roots)

    def existing(self, stage: str, hash: str) -> StageEntry:
        """A complete entry found by its hash (as ``results.json`` records it), with its manifest's key."""
        path = self.root / stage / hash / MANIFEST
        if not path.is_file():
            raise FileNotFoundError(f"{path.parent}: no complete {stage} entry {hash} in the store {self.root}")
        manifest = json.loads(path.read_text())
        entry = StageEntry(self.root, stage, manifest["config"], manifest["inputs"], self.roots)
        if entry.hash != hash:  # written before keys named the store relative to it: its key as written
            entry = StageEntry(self.root, stage, manifest["config"], manifest["inputs"], ())
        if entry.hash != hash:
            raise ValueError(f"{path}: the manifest's key hashes to {entry.hash}, not {hash}")
        return entry
