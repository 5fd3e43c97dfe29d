"""Stage ``world``: generate the embedded driving world into the stage store (``walt-synth``)."""

from __future__ import annotations

import json
import logging
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from walt.stages.registry import StageContext, register_stage
from walt.stages.store import StageEntry, StageStore
from walt.utils.io import atomic_write_json

log = logging.getLogger(__name__)


def world_config(cfg_world) -> Any:
    from walt.data.synth.config import WorldConfig

    container = OmegaConf.to_container(cfg_world, resolve=True) if isinstance(cfg_world, DictConfig) else cfg_world
    if container.get("kind", "embedded") != "embedded":
        from walt.utils.config import ConfigError

        raise ConfigError(
            f"world.kind={container['kind']}: there is no embedded world (its logs, maps and BEV rasters) to build "
            "or read; the embedded world model trains on it, so on NAVSIM logs give your own world model's tokens "
            "(world_model=external world_model.name=... world_model.store=...; README 'Your NAVSIM data')"
        )
    return WorldConfig.from_dict(container)


def world_entry(store_root: str | Path, cfg_world) -> StageEntry:
    """The store entry of the world ``cfg_world`` describes (its hash covers what shapes the content)."""
    return StageStore(store_root).entry("world", world_config(cfg_world).key())


def summarize_world(logs: list[dict]) -> dict[str, Any]:
    """Class balance, command x behaviour, templates and clean-scene rates per split."""
    from walt.data.behavior import BEHAVIOR_CLASSES, class_name

    out = {}
    for split in ("train", "val", "test"):
        rows = [s for s in logs if s["split"] == split]
        behavior = [b for s in rows for b in s["behavior"]]
        command = [c for s in rows for c in s["command"]]
        n = len(behavior)
        checks = {}
        for s in rows:
            for name, flags in s["clean"].items():
                checks.setdefault(name, []).extend(flags)
        names = [*BEHAVIOR_CLASSES, "other"]
        table = Counter(
            (class_name(b), ("left", "straight", "right", "unknown")[c]) for b, c in zip(behavior, command, strict=True)
        )
        out[split] = {
            "logs": len(rows),
            "scenes": n,
            "behavior": {k: Counter(class_name(b) for b in behavior).get(k, 0) for k in names},
            "braking": int(sum(b for s in rows for b in s["braking"])),
            "curve": int(sum(c for s in rows for c in s["curve"])),
            "command_x_behavior": {
                k: {c: table.get((k, c), 0) for c in ("left", "straight", "right", "unknown")} for k in names
            },
            "templates": dict(Counter(s["template"] for s in rows)),
            "twins": int(sum(s["twin"] for s in rows)),
            "clean_rate": {k: float(np.mean(v)) for k, v in checks.items()} if n else {},
            "attempts": int(sum(s["attempts"] for s in rows)),
        }
    return out


@register_stage(
    "world",
    help="generate the embedded driving world: NAVSIM-format logs, maps, metric caches",
    after=(),
    applies=lambda cfg: OmegaConf.select(cfg, "world.kind") == "embedded",
)
def run_world(cfg: DictConfig, ctx: StageContext) -> dict[str, Any]:
    if cfg.world.kind != "embedded":
        raise ValueError(f"world.kind={cfg.world.kind}: real logs are read in place, there is nothing to generate")
    from walt.data.synth.generate import generate
    from walt.data.synth.preview import render_world

    world = world_config(cfg.world)
    entry = ctx.store.entry("world", world.key())
    if not entry.is_complete():

        def make(work: Path) -> None:
            log.info("generating the embedded world into %s", work)  # under the lock: once, by one run
            result = generate(world, work)
            summary = {
                "seconds": result["seconds"],
                "workers": world.workers,
                "splits": summarize_world(result["logs"]),
            }
            atomic_write_json(work / "world.json", summary)

        entry.ensure(make)
    summary = json.loads((entry.path / "world.json").read_text())
    for split, s in summary["splits"].items():
        log.info("world %s: %d logs, %d scenes, behaviour %s", split, s["logs"], s["scenes"], s["behavior"])
    previews = []
    if world.preview:
        split = next(s for s in ("val", "test", "train") if summary["splits"][s]["logs"])
        previews = [str(p) for p in render_world(entry.path, ctx.output_dir / "preview", world.preview, split)]
        fewer = f" (one per log: split {split} has {len(previews)} logs)" if len(previews) < world.preview else ""
        log.info("%d previews in %s%s", len(previews), ctx.output_dir / "preview", fewer)
    return {"path": str(entry.path), "hash": entry.hash, "seconds": summary["seconds"], "previews": previews}
