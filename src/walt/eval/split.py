"""Scoring a whole split: metric caches on disk, the PDM-Closed references, processes, progress.

``metric_cache_paths`` finds a split's caches through navsim's metadata CSV; ``compute_references``
runs PDM-Closed for every scene (resumable chunks); ``score_split`` scores an agent's plans (or the
``human`` / ``constant_velocity`` baselines) on every scene with worker processes and a progress bar.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from walt.eval.scene import ScoringError, ScoringScene
from walt.eval.score import add_extended_comfort, score_scenes
from walt.utils.pool import process_pool

BASELINES = ("human", "constant_velocity")
CHUNK = 50  # scenes per worker task


def metric_cache_paths(root: str | Path) -> dict[str, Path]:
    """``{token: path}`` of a metric-cache folder, from ``metadata/*.csv`` (the first CSV, as navsim)."""
    root = Path(root)
    metas = sorted((root / "metadata").glob("*.csv"))
    if not metas:
        raise FileNotFoundError(f"{root}: no metric-cache metadata (metadata/*.csv); is this a metric cache?")
    lines = metas[0].read_text().splitlines()
    if not lines or lines[0].strip() != "file_name":
        raise ScoringError(f"{metas[0]}: expected a 'file_name' header")
    out = {}
    for line in lines[1:]:
        if line.strip():
            # <log>/unknown/<token>/metric_cache.pkl under this root: the embedded world writes these
            # relative paths; navsim's CSVs hold absolute ones, which go stale when a cache is moved
            path = root.joinpath(*Path(line.strip()).parts[-4:])
            out[path.parent.name] = path
    return out


def token_list_hash(tokens) -> str:
    return hashlib.sha256("\n".join(sorted(tokens)).encode()).hexdigest()[:16]


def read_scene(path: Path) -> ScoringScene:
    import lzma
    import pickle

    from walt.data.navsim.pickle_io import UnsafePickleError
    from walt.eval.metric_cache import read_metric_cache

    try:
        cache = read_metric_cache(path)
    except (OSError, EOFError, ValueError, lzma.LZMAError, pickle.UnpicklingError, UnsafePickleError) as err:
        raise ScoringError(f"{path}: cannot read the metric cache ({type(err).__name__}: {err})") from None
    return ScoringScene.from_cache(cache, str(path))


def map_speed_limits(maps_dir: Path | None, map_name: str, cache: dict) -> dict[str, float]:
    if maps_dir is None:
        return {}
    if map_name not in cache:
        path = Path(maps_dir) / f"{map_name}.json"
        cache[map_name] = (
            {str(lane["id"]): float(lane["speed_limit"]) for lane in json.loads(path.read_text())["lanes"]}
            if path.is_file()
            else {}
        )
    return cache[map_name]


def lane_speed_limit(scene: ScoringScene, limits: dict[str, float]) -> float | None:
    """The speed limit of the on-route lane under the rear axle (nearest on-route lane if none)."""
    import shapely

    if not limits or not scene.on_route.any():
        return None
    lanes, ids = scene.lanes[scene.on_route], scene.lane_ids[scene.on_route]
    point = shapely.Point(scene.ego_state[:2])
    inside = [i for i, lane in zip(ids, lanes, strict=True) if lane.contains(point)]
    lane = inside[0] if inside else ids[int(np.argmin([lane.distance(point) for lane in lanes]))]
    return limits.get(str(lane))


def reference_chunk(args) -> dict:
    from walt.eval.reference import pdm_closed

    paths, maps_dir = args
    limits_cache: dict = {}
    out = {"tokens": [], "poses": [], "proposal": [], "score": []}
    for path in paths:
        scene = read_scene(Path(path))
        limit = lane_speed_limit(scene, map_speed_limits(maps_dir, scene.map_name, limits_cache))
        ref = pdm_closed(scene, limit)
        out["tokens"].append(scene.token)
        out["poses"].append(ref["poses"])
        out["proposal"].append(ref["proposal"])
        out["score"].append(ref["score"])
    return {k: np.asarray(v) for k, v in out.items()}


def _pool(workers: int):
    return process_pool(workers, spawn=True)


def _run_chunks(fn, tasks: list, workers: int, desc: str, progress: bool, sizes: list[int]):
    bar = tqdm(total=sum(sizes), desc=desc, unit="scene", disable=not progress)
    try:
        if workers <= 1:
            for task, n in zip(tasks, sizes, strict=True):
                yield fn(task)
                bar.update(n)
            return
        with _pool(workers) as pool:
            for out, n in zip(pool.map(fn, tasks), sizes, strict=True):
                yield out
                bar.update(n)
    finally:
        bar.close()


def compute_references(
    paths: dict[str, Path], work: Path, maps_dir: Path | None = None, workers: int = 2, progress: bool = True
) -> dict[str, np.ndarray]:
    """PDM-Closed poses for every scene of ``paths``; chunks are kept in ``work`` so a rerun resumes."""
    from walt.utils.io import atomic_open

    work.mkdir(parents=True, exist_ok=True)
    tokens = sorted(paths)
    chunks = [tokens[i : i + CHUNK] for i in range(0, len(tokens), CHUNK)]
    todo = [k for k in range(len(chunks)) if not (work / f"chunk_{k:05d}.npz").is_file()]
    tasks = [([str(paths[t]) for t in chunks[k]], maps_dir) for k in todo]
    for k, out in zip(
        todo,
        _run_chunks(reference_chunk, tasks, workers, "PDM-Closed", progress, [len(chunks[k]) for k in todo]),
        strict=True,
    ):
        with atomic_open(work / f"chunk_{k:05d}.npz") as f:
            np.savez(f, **out)
    parts = [np.load(work / f"chunk_{k:05d}.npz") for k in range(len(chunks))]
    merged = {key: np.concatenate([p[key] for p in parts]) for key in ("tokens", "poses", "proposal", "score")}
    return merged


def constant_velocity_plan(scene: ScoringScene) -> np.ndarray:
    """navsim's ConstantVelocityAgent: (k + 1) 0.5 s x |v| straight ahead."""
    speed = float(np.hypot(scene.ego_state[3], scene.ego_state[4]))
    plan = np.zeros((8, 3))
    plan[:, 0] = speed * 0.5 * np.arange(1, 9)
    return plan


def _score_chunk(args):
    paths, plans, references, versions, human_filter = args
    scenes = [read_scene(Path(p)) for p in paths]
    for s in scenes:
        s.reference = references.get(s.token)
    if isinstance(plans, str):
        if plans == "human":
            plans = np.stack([s.human_trajectory for s in scenes])
        elif plans == "constant_velocity":
            plans = np.stack([constant_velocity_plan(s) for s in scenes])
        else:
            raise ValueError(f"unknown baseline {plans!r}; expected one of {BASELINES}")
    return score_scenes(scenes, np.asarray(plans), versions, human_filter)


def score_split(
    paths: dict[str, Path],
    agent,
    references: dict[str, np.ndarray],
    versions=("v1", "v2"),
    human_filter: bool = True,
    workers: int = 2,
    progress: bool = True,
) -> list[dict]:
    """Rows (one per scene, sorted by token) of ``agent`` = ``{token: (8, 3)}`` or a baseline name."""
    tokens = sorted(paths)
    if not isinstance(agent, str):
        missing = [t for t in tokens if t not in agent]
        if missing:
            raise ScoringError(f"{len(missing)} scored scene(s) have no plan, e.g. {missing[:3]}")
    chunks = [tokens[i : i + CHUNK] for i in range(0, len(tokens), CHUNK)]
    tasks = [
        (
            [str(paths[t]) for t in c],
            agent if isinstance(agent, str) else np.stack([np.asarray(agent[t], dtype=np.float64) for t in c]),
            {t: references[t] for t in c if t in references},
            tuple(versions),
            human_filter,
        )
        for c in chunks
    ]
    rows, states = [], []
    name = agent if isinstance(agent, str) else "plans"
    for r, s in _run_chunks(_score_chunk, tasks, workers, f"scoring {name}", progress, [len(c) for c in chunks]):
        rows += r
        states.append(s)
    if "v2" in versions:
        add_extended_comfort(rows, np.concatenate(states))
    return rows


def write_rows_csv(path: Path, rows: list[dict]) -> None:
    from walt.utils.io import atomic_open

    with atomic_open(path, "w") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        for r in rows:
            writer.writerow({k: ("" if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()})


def available_workers(requested: int) -> int:
    return max(1, min(int(requested), os.cpu_count() or 1))


class BatchScorer:
    """Scores batches of plans by scene token (for a LightningModule's ``test_step``).

    Holds the split's metric-cache paths and PDM-Closed references; caches are read on demand.
    """

    def __init__(self, paths: dict[str, Path], references: dict[str, np.ndarray], human_filter: bool = True):
        self.paths, self.references, self.human_filter = paths, references, human_filter

    def __call__(self, tokens: list[str], plans: np.ndarray) -> tuple[list[dict], np.ndarray]:
        missing = [t for t in tokens if t not in self.paths]
        if missing:
            raise ScoringError(f"{len(missing)} scene(s) have no metric cache, e.g. {missing[:3]}")
        scenes = [read_scene(self.paths[t]) for t in tokens]
        for s in scenes:
            s.reference = self.references.get(s.token)
        return score_scenes(scenes, np.asarray(plans, dtype=np.float64), ("v1", "v2"), self.human_filter)
