"""Splits made of whole logs.

Scenes cut with ``frame_interval = 1`` share 13 of their 14 frames with their neighbours, so a
train scene and a test scene from the same log would leak the test future into training. A split
is therefore a set of logs (optionally narrowed to a token list, like navsim's ``navtrain``), and
the splits of one run must not share a log.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from walt.data.index import SceneFilter, SceneIndex
from walt.data.navsim import ReadPolicy

logger = logging.getLogger(__name__)

SPLITS = ("train", "val", "test")  # the split names a run may configure


@dataclass(frozen=True)
class SplitSpec:
    """Where a split's scenes come from.

    ``logs`` and ``tokens`` are lists or paths to a file: ``.txt`` (one name per line, ``#``
    comments) or ``.yaml``/``.json`` (a list, or navsim's scene-filter keys ``log_names``/``tokens``).
    ``logs=None`` takes every ``*.pkl`` in ``logs_dir``; with ``tokens`` set and ``logs=None`` the
    split's logs are those its tokens come from. ``num_future_frames`` overrides the data module's
    for this split only (navsim cuts its two-stage test splits with 8 future frames instead of 10).
    """

    logs_dir: str
    logs: list[str] | str | None = None
    tokens: list[str] | str | None = None
    frame_interval: int | None = 1
    num_future_frames: int | None = None


@dataclass
class Split:
    name: str
    spec: SplitSpec
    index: SceneIndex

    @property
    def log_names(self) -> list[str]:
        return [e.name for e in self.index.logs]


def load_names(value: list[str] | str | None, key: str) -> list[str] | None:
    """A list of names from a list or a file (see :class:`SplitSpec`); ``key`` is the navsim YAML key."""
    if value is None:
        return None
    if not isinstance(value, str | os.PathLike):
        return [str(v) for v in value]
    path = Path(value)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: list of {key} not found")
    text = path.read_text()
    if path.suffix in (".yaml", ".yml", ".json"):
        if path.suffix == ".json":
            data = json.loads(text)
        else:
            from omegaconf import OmegaConf

            data = OmegaConf.to_container(OmegaConf.create(text))
        if isinstance(data, Mapping):
            if key not in data:
                raise ValueError(f"{path}: no '{key}' key (found {sorted(data)})")
            data = data[key]
        if not isinstance(data, list):
            raise ValueError(f"{path}: '{key}' is not a list")
        return [str(v) for v in data]
    return [line.split("#")[0].strip() for line in text.splitlines() if line.split("#")[0].strip()]


def resolve_log_paths(spec: SplitSpec, split: str) -> list[Path]:
    root = Path(spec.logs_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"split '{split}': log directory {root} does not exist")
    names = load_names(spec.logs, "log_names")
    if names is None:
        paths = sorted(root.glob("*.pkl"))
        if not paths:
            raise FileNotFoundError(f"split '{split}': no *.pkl logs in {root}")
        return paths
    missing = [n for n in names if not (root / f"{n}.pkl").is_file()]
    if missing:
        raise FileNotFoundError(
            f"split '{split}': {len(missing)} listed log(s) not in {root}, e.g. {', '.join(missing[:5])}"
        )
    return [root / f"{n}.pkl" for n in dict.fromkeys(names)]


def build_split(
    name: str,
    spec: SplitSpec,
    scene_filter: SceneFilter,
    policy: ReadPolicy,
    index_dir: str | os.PathLike | None,
    workers: int = 0,
    progress: bool = True,
) -> Split:
    """Index a split's logs and narrow it to its tokens, checking that every token was found."""
    future = scene_filter.num_future_frames if spec.num_future_frames is None else int(spec.num_future_frames)
    sf = SceneFilter(scene_filter.num_history_frames, future, spec.frame_interval, scene_filter.has_route)
    paths = resolve_log_paths(spec, name)
    index = SceneIndex.build(paths, sf, policy, index_dir, workers, progress, desc=f"indexing {name} logs")
    dup = _duplicates(index.tokens)
    if dup:
        raise ValueError(f"split '{name}': scene token(s) {dup[:5]} occur in more than one scene of {spec.logs_dir}")
    tokens = load_names(spec.tokens, "tokens")
    if tokens is not None:
        wanted = np.array(list(dict.fromkeys(tokens)), dtype=str)
        found = np.isin(wanted, index.tokens)
        if not found.all():
            miss = wanted[~found]
            raise ValueError(
                f"split '{name}': {len(miss)} token(s) are not scenes of the logs in {spec.logs_dir} "
                f"(with frame_interval={spec.frame_interval}, has_route={sf.has_route}), e.g. {', '.join(miss[:5])}"
            )
        index = index.select(np.flatnonzero(np.isin(index.tokens, wanted)))
    _warn_problems(name, index)
    return Split(name, spec, index)


def _warn_problems(name: str, index: SceneIndex) -> None:
    reports = index.reports()
    counts = {
        "short log(s) without scenes": sum(r.short for r in reports),
        "log(s) with frame gaps not 0.5 s apart": sum(r.irregular_gaps > 0 for r in reports),
        "scene(s) kept across such gaps": sum(r.irregular_scenes for r in reports),
        "irregular scene(s) skipped": sum(r.skipped_irregular for r in reports),
        "malformed scene(s) skipped": sum(len(r.skipped_bad) for r in reports),
        "malformed frame(s) outside scenes": sum(r.bad_frames_outside for r in reports),
    }
    found = ", ".join(f"{v} {k}" for k, v in counts.items() if v)
    if found:
        logger.warning("split '%s': %s (walt-train stage=data lists them)", name, found)


def check_disjoint(splits: Mapping[str, Split]) -> None:
    """Refuse splits that share a log (by log name), listing what they share."""
    names = list(splits)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            shared = sorted(set(splits[a].log_names) & set(splits[b].log_names))
            if shared:
                raise ValueError(
                    f"splits '{a}' and '{b}' share {len(shared)} log(s), e.g. {', '.join(shared[:5])}: "
                    "splits must be made of whole logs (neighbouring scenes overlap by 13 frames)"
                )


def _duplicates(tokens: np.ndarray) -> list[str]:
    uniq, counts = np.unique(tokens, return_counts=True)
    return uniq[counts > 1].tolist()
