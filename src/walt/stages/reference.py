"""Stage ``reference``: the PDM-Closed reference of every scored scene, once per world and split."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from walt.stages.registry import StageContext, register_stage
from walt.stages.store import StageEntry, StageStore
from walt.stages.world import world_entry
from walt.utils.config import ConfigError
from walt.utils.io import atomic_write_json

log = logging.getLogger(__name__)
# bump when the scorer's numbers change; it keys the reference and eval entries and stamps score files
# (2: the speed fit's penalty matrix as navsim computes it; 3: nuPlan's 30 deg "ahead" and 0.05 m/s
# stopped-track thresholds, v2's observation of t = 0 ... 4 s, navsim's microsecond time stamps;
# all checked against navsim's own code: experiments/results/pdm_exactness/)
SCORER_VERSION = "walt-pdm-3 (navsim v1.1 PDMS, v2.2 EPDMS)"
# bump when PDM-Closed's output changes (2: its scorer's 0.05 m/s stopped tracks; the chosen proposal's IDM
# poses, not their tracked states, as navsim)
REFERENCE_VERSION = 2


def split_metric_cache(cfg: DictConfig) -> Path:
    """The scored split's metric-cache folder, ``<eval.metric_cache>/<eval.split>``."""
    if not cfg.eval.metric_cache:
        raise ConfigError(
            f"world.kind={cfg.world.kind} has no metric cache to score plans with: score real logs with navsim's "
            "own scorer (walt-train stage=plan writes the plans; docs/evaluation.md), or set eval.metric_cache "
            "to a walt-format metric cache (<root>/<split>/<log>/unknown/<token>/metric_cache.pkl)"
        )
    return Path(str(cfg.eval.metric_cache)) / str(cfg.eval.split)


def metric_cache_splits(cfg: DictConfig) -> dict[str, set[str]]:
    """``{split: scene tokens}`` of every split that has a metric cache under ``eval.metric_cache``."""
    from walt.eval.split import metric_cache_paths

    root = Path(str(cfg.eval.metric_cache)) if has_metric_cache(cfg) else None
    if root is None or not root.is_dir():
        return {}
    return {d.name: set(metric_cache_paths(d)) for d in sorted(root.iterdir()) if (d / "metadata").is_dir()}


def has_metric_cache(cfg: DictConfig) -> bool:
    return OmegaConf.select(cfg, "eval.metric_cache") is not None


def reference_entry(cfg: DictConfig) -> StageEntry:
    key = {"split": str(cfg.eval.split), "scorer": SCORER_VERSION, "reference": REFERENCE_VERSION}
    inputs = {"world": world_entry(cfg.paths.store, cfg.world).hash} if cfg.world.kind == "embedded" else {}
    if cfg.world.kind != "embedded":
        key["metric_cache"] = str(cfg.eval.metric_cache)
    maps = str(cfg.eval.maps) if cfg.eval.maps else None
    if cfg.world.kind != "embedded" or maps != str(world_entry(cfg.paths.store, cfg.world).path / "maps"):
        key["maps"] = maps  # the speed limits (the embedded world's own maps are named by its hash)
    return StageStore(cfg.paths.store).entry("reference", key, inputs)


def load_references(cfg: DictConfig) -> dict[str, np.ndarray]:
    entry = reference_entry(cfg)
    path = entry.path / "reference.npz"
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: no PDM-Closed reference for split {cfg.eval.split}; run walt-train stage=reference"
        )
    data = np.load(path)
    return dict(zip(data["tokens"].tolist(), data["poses"], strict=True))


def build_references(cfg: DictConfig) -> StageEntry:
    from walt.eval.split import available_workers, compute_references, metric_cache_paths
    from walt.utils.io import atomic_open

    entry = reference_entry(cfg)
    if entry.is_complete():
        return entry
    paths = metric_cache_paths(split_metric_cache(cfg))
    maps = Path(cfg.eval.maps) if cfg.eval.maps else None

    def make(work: Path) -> None:
        refs = compute_references(
            paths, work / "chunks", maps, available_workers(cfg.eval.workers), bool(cfg.eval.progress)
        )
        with atomic_open(work / "reference.npz") as f:
            np.savez(f, **refs)
        counts = np.bincount(refs["proposal"], minlength=15)
        atomic_write_json(
            work / "summary.json",
            {
                "split": str(cfg.eval.split),
                "scenes": len(refs["tokens"]),
                "scorer": SCORER_VERSION,
                "proposal_counts": counts.tolist(),
                "mean_internal_score": float(refs["score"].mean()),
            },
        )
        shutil.rmtree(work / "chunks")

    return entry.ensure(make)


@register_stage(
    "reference",
    help="PDM-Closed reference per scored scene (IDM proposals from the present only), beside the metric cache",
    after=("data",),
    applies=has_metric_cache,
)
def run_reference(cfg: DictConfig, ctx: StageContext) -> dict[str, Any]:
    entry = build_references(cfg)
    log.info("PDM-Closed references for %s: %s", cfg.eval.split, entry.path)
    return {"path": str(entry.path), "hash": entry.hash}
