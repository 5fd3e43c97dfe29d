"""Generate the embedded world: every log from its own keyed random stream, in parallel, resumably.

Each split's logs get their templates in exact proportion to the weights (``template_plan``), and
log ``i`` of split ``s`` is drawn from ``numpy.random.default_rng([seed, s, i, attempt])``, so the
world does not depend on the number of worker processes. Each log's files are written atomically
and a ``done/<split>/<log>.json`` marker is written last: an interrupted run resumes with the logs
that have no marker.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from walt.data.navsim import ReadPolicy, cut_log, parse_frames, write_log
from walt.data.synth.annotate import recorded_label, scene_clean, step_violations
from walt.data.synth.config import SCORED_SPLITS, SPLITS, WorldConfig
from walt.data.synth.logwriter import episode_frames
from walt.data.synth.metric_cache import build_metric_cache
from walt.data.synth.scenarios import TEMPLATES
from walt.data.synth.simulate import DT, Episode, Trace, simulate
from walt.eval.metric_cache import write_metric_cache
from walt.utils.io import atomic_write_json, atomic_write_text
from walt.utils.keyed_random import keyed_permutation
from walt.utils.pool import process_pool

MAX_ATTEMPTS = 8
PRE_ROLL = 1.0  # seconds simulated before a log's first frame


def log_name(split: str, index: int) -> str:
    return f"embedded-{split}-{index:05d}"


def _window(t0: float | None, n_scenes: int, duration: float) -> float | None:
    """Snap the first scene's current time to the 10 Hz grid and keep the log inside the episode."""
    if t0 is None:
        return None
    t0 = round(max(t0, PRE_ROLL + 1.5) / DT) * DT
    last_needed = t0 + 0.5 * (n_scenes - 1) + 5.0
    if last_needed > duration - DT:
        return None
    return t0


@dataclass
class Drawn:
    """One accepted episode of a log: the simulation and where its scenes start."""

    template: str
    attempt: int
    episode: Episode
    trace: Trace
    t0: float  # current time of the first scene
    transform: np.ndarray  # local -> global (x, y, yaw)


def template_plan(cfg: WorldConfig, split: str) -> list[str]:
    """The template of every log of ``split``: counts proportional to the weights (largest remainder),
    spread over the log indices by a permutation keyed by (seed, split), so shares are exact."""
    n = cfg.logs[split]
    names = sorted(k for k, w in cfg.templates.items() if w > 0)
    weights = np.array([cfg.templates[k] for k in names], dtype=float)
    quota = n * weights / weights.sum()
    counts = np.floor(quota).astype(int)
    for k in np.argsort(-(quota - counts), kind="stable")[: n - counts.sum()]:
        counts[k] += 1
    plan = [name for name, c in zip(names, counts, strict=True) for _ in range(c)]
    order = keyed_permutation(cfg.seed, n, "templates", split)
    return [plan[k] for k in order]


def draw_episode(cfg: WorldConfig, split: str, index: int, template: str | None = None) -> Drawn:
    """The episode of log ``index`` of ``split``: deterministic in (seed, split, index)."""
    template = template or template_plan(cfg, split)[index]
    n_scenes = cfg.scenes_per_log[split]
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng([cfg.seed, SPLITS.index(split), index, attempt])
        episode, anchor = TEMPLATES[template](rng, "agent")
        trace = simulate(episode)
        t0 = _window(anchor(trace), n_scenes, episode.duration)
        if t0 is not None:
            transform = np.array([rng.uniform(-3000, 3000), rng.uniform(-3000, 3000), rng.uniform(-np.pi, np.pi)])
            return Drawn(template, attempt, episode, trace, t0, transform)
    raise RuntimeError(f"{log_name(split, index)}: no usable {template} episode in {MAX_ATTEMPTS} attempts")


def make_log(cfg: WorldConfig, split: str, index: int, root: str, template: str | None = None) -> dict:
    """Simulate, label, check and write one log (skipped when its done-marker exists)."""
    root = Path(root)
    name = log_name(split, index)
    marker = root / "done" / split / f"{name}.json"
    if marker.is_file():
        return json.loads(marker.read_text())
    n_scenes = cfg.scenes_per_log[split]
    drawn = draw_episode(cfg, split, index, template)
    episode, trace = drawn.episode, drawn.trace
    times = drawn.t0 + 0.5 * np.arange(n_scenes)
    labels = [recorded_label(trace, float(t)) for t in times]
    lengths = np.array([a.length for a in episode.agents])
    widths = np.array([a.width for a in episode.agents])
    violations = step_violations(episode.road, episode.ego.route, trace, lengths, widths)
    clean = [scene_clean(violations, float(t)) for t in times]
    token_key = ("walt-embedded", cfg.seed, split, index)
    frames = episode_frames(episode, trace, drawn.t0, n_scenes, name, token_key, drawn.transform, labels)
    cut = cut_log(parse_frames(frames, name), frame_interval=1, policy=ReadPolicy(strict=True))
    if len(cut.tokens) != n_scenes:  # the reader must see exactly the scenes we labelled
        raise RuntimeError(f"{name}: the reader cuts {len(cut.tokens)} scenes, expected {n_scenes}")
    road = episode.road.transformed(drawn.transform)
    road.name = name
    road.save(root / "maps" / f"{name}.json")
    write_log(root / "navsim_logs" / split / f"{name}.pkl", frames)
    if split in SCORED_SPLITS:
        for k in range(n_scenes):
            cache = build_metric_cache(road, episode.ego.route, frames, k + 3)
            write_metric_cache(root / "metric_cache" / split, cache)
    stats = {
        "log": name,
        "split": split,
        "template": drawn.template,
        "twin": episode.twin,
        "cause": episode.cause,
        "attempts": drawn.attempt + 1,
        "tokens": list(cut.tokens),
        "behavior": [lab["behavior"] for lab in labels],
        "braking": [lab["braking"] for lab in labels],
        "curve": [lab["curve"] for lab in labels],
        "command": [int(np.argmax(frames[k + 3]["driving_command"])) for k in range(n_scenes)],
        "clean": {check: [c[check] for c in clean] for check in violations},
    }
    atomic_write_json(marker, stats)
    return stats


def _job(args):
    return make_log(*args)


def generate(cfg: WorldConfig, root: str | Path) -> dict:
    """Write the whole world under ``root``; returns the per-log statistics and the wall time."""
    root = Path(root)
    jobs = [(cfg, split, i, str(root), t) for split in SPLITS for i, t in enumerate(template_plan(cfg, split))]
    started = time.perf_counter()
    bar = tqdm(total=len(jobs), desc="embedded world", unit="log", disable=not cfg.progress)
    logs = []
    if cfg.workers > 1 and len(jobs) > 1:
        with process_pool(cfg.workers) as pool:
            for stats in pool.map(_job, jobs, chunksize=4):
                logs.append(stats)
                bar.update()
    else:
        for job in jobs:
            logs.append(_job(job))
            bar.update()
    bar.close()
    for split in SPLITS:
        names = [s["log"] for s in logs if s["split"] == split]
        atomic_write_text(root / "splits" / f"{split}.txt", "".join(f"{n}\n" for n in names))
    for split in SCORED_SPLITS:  # paths relative to the split's cache folder: right after the entry's rename
        caches = root / "metric_cache" / split
        paths = sorted(caches.glob("*/unknown/*/metric_cache.pkl"))
        atomic_write_text(
            caches / "metadata" / "metric_cache_metadata_node_0.csv",
            "file_name\n" + "".join(f"{p.relative_to(caches)}\n" for p in paths),
        )
    return {"logs": logs, "seconds": round(time.perf_counter() - started, 2)}
