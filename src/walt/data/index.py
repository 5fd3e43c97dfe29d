"""The scene index: every scene of a set of logs as flat arrays, cached on disk.

Parsing thousands of log pickles on every run is slow, so each log directory (with one scene
filter and read policy) gets one cache file, ``<index_dir>/<key>.npz``, holding the scenes of
every log indexed so far. A log whose size or modification time changed is parsed again; the
others are reused. The cache is written atomically, so an interrupted build leaves the previous
one intact and the next run resumes from it.
"""

from __future__ import annotations

import json
import logging
import os
import zipfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from walt.data.behavior import RULE_VERSION, label_behavior
from walt.data.navsim import LogFormatError, LogReport, ReadPolicy, cut_log, parse_frames, read_log
from walt.utils.hashing import config_hash
from walt.utils.io import atomic_open, file_fingerprint
from walt.utils.pool import process_pool

logger = logging.getLogger(__name__)

INDEX_VERSION = 3  # bump when what is stored per scene changes

# per-scene arrays, in the order they are stored
FIELDS = (
    "token",  # (N,) str, the scene id
    "log",  # (N,) int32 position of the scene's log in ``SceneIndex.logs``
    "current",  # (N,) int32 index of the current frame within its log
    "timestamp",  # (N,) int64 microseconds
    "global_pose",  # (N, 3) float64
    "trajectory",  # (N, 8, 3) float32
    "future",  # (N, F, 3) float32
    "history",  # (N, H, 3) float32
    "ego_status",  # (N, 8) float32
    "behavior",  # (N,) int8, see walt.data.behavior: the recorded label where the log has one, else the rule's
    "braking",  # (N,) bool
    "curve",  # (N,) bool
    "behavior_rule",  # (N,) int8, the label rule's class (for comparison with recorded labels)
    "recorded",  # (N,) bool, whether behavior/braking/curve were recorded by the embedded world
    "template",  # (N,) str, the embedded world's scenario template ("" for real logs)
    "irregular",  # (N,) bool
)


@dataclass(frozen=True)
class SceneFilter:
    """navsim's ``SceneFilter`` fields that decide how logs are cut."""

    num_history_frames: int = 4
    num_future_frames: int = 10
    frame_interval: int | None = None
    has_route: bool = True


@dataclass
class LogEntry:
    name: str
    path: str
    fingerprint: list[int]  # walt.utils.io.file_fingerprint of the log when it was indexed
    offset: int  # first row of this log's scenes
    count: int
    report: dict


class SceneIndex:
    """Scenes of an ordered list of logs; row ``i`` is the scene with ``scene_idx == i``."""

    def __init__(self, arrays: dict[str, np.ndarray], logs: list[LogEntry], scene_filter: SceneFilter):
        self.arrays = arrays
        self.logs = logs
        self.scene_filter = scene_filter

    def __len__(self) -> int:
        return len(self.arrays["token"])

    @property
    def tokens(self) -> np.ndarray:
        return self.arrays["token"]

    @property
    def log_names(self) -> np.ndarray:
        """(N,) log name of every scene."""
        names = np.array([e.name for e in self.logs] or [""])
        return names[self.arrays["log"]]

    def reports(self) -> list[LogReport]:
        return [LogReport(**e.report) for e in self.logs]

    def select(self, rows: np.ndarray) -> SceneIndex:
        """The scenes at increasing ``rows``; logs without a selected scene are dropped."""
        rows = np.asarray(rows, dtype=np.int64)
        if np.any(np.diff(rows) <= 0):
            raise ValueError("SceneIndex.select needs increasing rows (each log's scenes stay contiguous)")
        used = np.unique(self.arrays["log"][rows])
        remap = np.full(len(self.logs), -1, dtype=np.int32)
        remap[used] = np.arange(len(used), dtype=np.int32)
        arrays = {k: v[rows] for k, v in self.arrays.items()}
        arrays["log"] = remap[arrays["log"]]
        logs = []
        for new, old in enumerate(used):
            e = self.logs[old]
            members = np.flatnonzero(arrays["log"] == new)
            logs.append(replace(e, offset=int(members[0]), count=len(members)))
        return SceneIndex(arrays, logs, self.scene_filter)

    # ------------------------------------------------------------------ building

    @classmethod
    def build(
        cls,
        log_paths: Sequence[str | os.PathLike],
        scene_filter: SceneFilter | None = None,
        policy: ReadPolicy | None = None,
        cache_dir: str | os.PathLike | None = None,
        workers: int = 0,
        progress: bool = True,
        desc: str = "indexing logs",
    ) -> SceneIndex:
        """Index ``log_paths`` (all from one directory), reusing the cache for unchanged logs."""
        scene_filter = scene_filter or SceneFilter()
        policy = policy or ReadPolicy()
        paths = sorted((Path(p).resolve() for p in log_paths), key=lambda p: p.stem)
        if len({p.parent for p in paths}) > 1:
            raise ValueError("SceneIndex.build expects logs of a single directory")
        names = [p.stem for p in paths]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate log names in {paths[0].parent}")
        cache_file = None
        cached: dict[str, tuple[LogEntry, dict[str, np.ndarray]]] = {}
        if cache_dir is not None and paths:
            key = config_hash(
                {
                    "version": INDEX_VERSION,
                    "behavior_rule": RULE_VERSION,
                    "dir": str(paths[0].parent),
                    "filter": asdict(scene_filter),
                    "policy": asdict(policy),
                }
            )
            cache_file = Path(cache_dir) / f"{paths[0].parent.name}-{key}.npz"
            cached = _load_cache(cache_file)

        fresh: dict[str, tuple[LogEntry, dict[str, np.ndarray]]] = {}
        todo = []
        for p in paths:
            hit = cached.get(p.stem)
            if hit is not None and tuple(hit[0].fingerprint) == file_fingerprint(p):
                fresh[p.stem] = hit
            else:
                todo.append(p)
        if todo:
            jobs = [(str(p), scene_filter, policy) for p in todo]
            bar = tqdm(total=len(todo), desc=desc, unit="log", disable=not progress, leave=False)
            if workers > 0 and len(todo) > 1:
                with process_pool(workers) as pool:
                    for p, result in zip(todo, pool.map(_index_log, jobs, chunksize=8), strict=True):
                        fresh[p.stem] = result
                        bar.update()
            else:
                for p, job in zip(todo, jobs, strict=True):
                    fresh[p.stem] = _index_log(job)
                    bar.update()
            bar.close()
            if cache_file is not None:
                _save_cache(cache_file, {**cached, **fresh}, scene_filter)
        return _assemble([fresh[n] for n in names], scene_filter)


def _index_log(job: tuple[str, SceneFilter, ReadPolicy]) -> tuple[LogEntry, dict[str, np.ndarray]]:
    path, sf, policy = job
    fingerprint = list(file_fingerprint(path))
    arrays = parse_frames(read_log(path), path)
    cut = cut_log(arrays, sf.num_history_frames, sf.num_future_frames, sf.frame_interval, sf.has_route, None, policy)
    rule, braking, curve = label_behavior(cut.history, cut.trajectory, cut.ego_status)
    n = len(cut.tokens)
    recorded = np.array([r is not None for r in cut.recorded], dtype=bool)
    behavior = rule.copy()
    for k in np.flatnonzero(recorded):
        behavior[k] = cut.recorded[k]["behavior"]
        braking[k] = bool(cut.recorded[k].get("braking", braking[k]))
        curve[k] = bool(cut.recorded[k].get("curve", curve[k]))
    templates = [str(r.get("template", "")) if r is not None else "" for r in cut.recorded]
    with np.errstate(over="ignore"):  # overflow to inf is checked below, per scene
        data = {
            "token": np.array(cut.tokens, dtype=str) if n else np.zeros(0, dtype="<U16"),
            "log": np.zeros(n, dtype=np.int32),
            "current": cut.current.astype(np.int32),
            "timestamp": cut.timestamp.astype(np.int64),
            "global_pose": cut.global_pose.astype(np.float64),
            "trajectory": cut.trajectory.astype(np.float32),
            "future": cut.future.astype(np.float32),
            "history": cut.history.astype(np.float32),
            "ego_status": cut.ego_status.astype(np.float32),
            "behavior": behavior.astype(np.int8),
            "braking": braking,
            "curve": curve,
            "behavior_rule": rule.astype(np.int8),
            "recorded": recorded,
            "template": np.array(templates, dtype=str) if n else np.zeros(0, dtype="<U16"),
            "irregular": cut.irregular.astype(bool),
        }
    for key in ("trajectory", "future", "history", "ego_status") if n else ():
        bad = ~np.isfinite(data[key].reshape(n, -1)).all(axis=1)
        if bad.any():
            token = data["token"][np.flatnonzero(bad)[0]]
            raise LogFormatError(path, str(token), f"{key} does not fit in float32 (poses or dynamics too large)")
    entry = LogEntry(Path(path).stem, str(path), fingerprint, 0, n, asdict(cut.report))
    return entry, data


def _assemble(parts: list[tuple[LogEntry, dict[str, np.ndarray]]], sf: SceneFilter) -> SceneIndex:
    logs, offset = [], 0
    for e, _ in parts:
        logs.append(replace(e, offset=offset))
        offset += e.count
    if parts:
        arrays = {k: np.concatenate([d[k] for _, d in parts]) for k in FIELDS if k != "log"}
        arrays["log"] = np.repeat(np.arange(len(parts), dtype=np.int32), [e.count for e, _ in parts])
    else:
        arrays = _assemble_empty(sf)
    return SceneIndex(arrays, logs, sf)


def _assemble_empty(sf: SceneFilter) -> dict[str, np.ndarray]:
    nh, nf = sf.num_history_frames, sf.num_future_frames
    shapes = {
        "global_pose": (0, 3),
        "trajectory": (0, 8, 3),
        "future": (0, nf, 3),
        "history": (0, nh, 3),
        "ego_status": (0, 8),
    }
    dtypes = {
        "token": "<U16",
        "log": np.int32,
        "current": np.int32,
        "timestamp": np.int64,
        "global_pose": np.float64,
        "behavior": np.int8,
        "braking": bool,
        "curve": bool,
        "behavior_rule": np.int8,
        "recorded": bool,
        "template": "<U16",
        "irregular": bool,
    }
    return {k: np.zeros(shapes.get(k, (0,)), dtype=dtypes.get(k, np.float32)) for k in FIELDS}


def _save_cache(path: Path, entries: dict[str, tuple[LogEntry, dict[str, np.ndarray]]], sf: SceneFilter) -> None:
    order = sorted(entries)
    index = _assemble([entries[n] for n in order], sf)
    meta = {"version": INDEX_VERSION, "logs": [asdict(e) for e in index.logs]}
    payload = {k: v for k, v in index.arrays.items()}
    payload["token"] = payload["token"].astype(str)
    payload["template"] = payload["template"].astype(str)
    payload["meta_json"] = np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8)
    with atomic_open(path, "wb") as f:
        np.savez(f, **payload)


def _load_cache(path: Path) -> dict[str, tuple[LogEntry, dict[str, np.ndarray]]]:
    if not path.is_file():
        return {}
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(bytes(z["meta_json"]).decode("utf-8"))
            arrays = {k: z[k] for k in FIELDS}
        entries = [LogEntry(**e) for e in meta["logs"]] if meta.get("version") == INDEX_VERSION else []
    except (OSError, ValueError, KeyError, TypeError, zipfile.BadZipFile) as e:  # damaged: rebuilt, never trusted
        logger.warning("scene index cache %s is unreadable (%s); rebuilding it", path, e)
        return {}
    out = {}
    for entry in entries:
        rows = slice(entry.offset, entry.offset + entry.count)
        out[entry.name] = (entry, {k: v[rows] for k, v in arrays.items()})
    return out


__all__ = ["FIELDS", "INDEX_VERSION", "LogEntry", "LogFormatError", "SceneFilter", "SceneIndex"]
