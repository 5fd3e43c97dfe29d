"""Stage ``data``: index every split's logs and summarise them (scenes, behaviours, ranges, problems)."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path
from typing import Any

from hydra.utils import instantiate
from omegaconf import DictConfig

from walt.stages.keys import Reads, keyed
from walt.stages.registry import StageContext, register_stage
from walt.utils.hashing import config_hash
from walt.utils.io import atomic_write_json

log = logging.getLogger(__name__)

TRAINING_SPLITS = ("train", "val")  # what Stage 1 and Stage 2 train and select on
NO_TOKENS = {"token_store": None, "token_store_hash": None, "shuffle_tokens": False}  # a stage that reads none
# what the data stage's scene index and summary do not read (the loaders' settings)
NOT_SCENES = ("data.shuffle_tokens", "data.eval_batch_size", "data.seed")


def training_data_unread(cfg: DictConfig, tokens: bool) -> tuple[str, ...]:
    """The data settings a training stage overrides, so does not read: every split but train and val
    (the test split is planned and scored later, so replacing it — navtest, a private test set — reuses
    the trained stages), and without tokens, the blind control's shuffling."""
    unread = tuple(f"data.splits.{n}" for n in cfg.data.splits if n not in TRAINING_SPLITS)
    return unread if tokens else (*unread, "data.shuffle_tokens")


def training_datamodule(cfg: DictConfig, tokens: bool, **overrides: Any):
    """The data module a training stage fits on: ``cfg.data`` with its train and val splits only, and
    without the world model's tokens unless ``tokens``."""
    return instantiate(
        cfg.data, splits=only_splits(cfg, *TRAINING_SPLITS), **({} if tokens else NO_TOKENS), **overrides
    )


def only_splits(cfg: DictConfig, *names: str) -> dict[str, Any]:
    """``data.splits`` with every split but ``names`` set to ``None`` (an ``instantiate`` override merges
    into the config's mapping, so the others must be named to be left out)."""
    return {name: (spec if name in names else None) for name, spec in cfg.data.splits.items()}


DATA_READS = Reads(("data",), NOT_SCENES)


@register_stage(
    "data", help="index the logs of every split and summarise them", after=("world",), reads=lambda cfg: DATA_READS
)
def run_data(cfg: DictConfig, ctx: StageContext) -> dict[str, Any]:
    from walt.data.behavior import RULE_VERSION
    from walt.data.index import INDEX_VERSION
    from walt.data.summary import plot_summary, summarize, summary_markdown

    if cfg.world.kind == "embedded":
        from walt.stages.world import world_entry

        entry = world_entry(cfg.paths.store, cfg.world)
        if not entry.is_complete():
            raise FileNotFoundError(
                f"the embedded world {entry.hash} has not been generated yet: run `walt-synth` "
                "(or `walt-train stage=world`) with the same world/scale options first"
            )
    datamodule = instantiate(cfg.data, **NO_TOKENS)  # the summary needs no tokens
    splits = datamodule.build_splits()
    logs = {name: [(e.name, *e.fingerprint) for e in s.index.logs] for name, s in splits.items()}
    key = keyed(cfg, DATA_READS) | {"index_version": INDEX_VERSION, "behavior_rule": RULE_VERSION}
    entry = ctx.store.entry("data", key, {"logs": config_hash(logs)})

    def make(work: Path) -> None:
        summary = summarize(splits)
        atomic_write_json(work / "summary.json", summary)
        (work / "summary.md").write_text(summary_markdown(summary))
        plot_summary(splits, work / "summary.png")

    entry.ensure(make)
    summary = json.loads((entry.path / "summary.json").read_text())
    for name in ("summary.md", "summary.png"):
        shutil.copy2(entry.path / name, ctx.output_dir / f"data_{name}")
    _print(summary)
    log.info("data summary: %s", entry.path / "summary.md")
    return {"path": str(entry.path), "hash": entry.hash, "scenes": {name: s["scenes"] for name, s in summary.items()}}


def _print(summary: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    from walt.data.behavior import BEHAVIOR_CLASSES

    names = list(summary)
    table = Table(title="walt data summary")
    table.add_column("")
    for n in names:
        table.add_column(n, justify="right")
    for key in ("logs", "scenes"):
        table.add_row(key, *(str(summary[n][key]) for n in names))
    for cls in (*BEHAVIOR_CLASSES, "other"):
        table.add_row(cls, *(str(summary[n]["behavior"][cls]) for n in names))
    Console().print(table)
