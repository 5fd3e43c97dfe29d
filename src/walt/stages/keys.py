"""What a stage's key is made of: the config sections it reads, as composed, minus ``NOT_KEYED``.

A stage names the sections it reads (:class:`Reads`: dotted paths, and the leaves under them it
overrides and so does not read); its key is those sections' resolved values with every leaf in
``NOT_KEYED`` (or unread) left out, plus the hashes of the entries it reads (its inputs). The stage
builds its task and data from the same sections, so a setting it reads cannot be missing from its
key (``tests/test_stage_keys.py`` perturbs every leaf of every training stage to check it).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from omegaconf import DictConfig, OmegaConf

from walt.utils.config import plain

# Settings that decide how a stage runs, not what it makes: changing one leaves its output the same
# (``compile`` up to float rounding, as the reduction order across DDP ranks does), so none is keyed.
NOT_KEYED = frozenset(
    {
        "checkpoint_every_n_steps",  # how often last.ckpt is written (a resumed run continues exactly)
        *(f"{stage}.compile" for stage in ("world_model", "tokenizer", "planner")),
        "world_model.workers",  # BEV rendering processes
        "world_model.num_workers",  # DataLoader workers
        "world_model.progress",
        "data.num_workers",
        "data.index_workers",
        "data.progress",
        "data.index_dir",  # where the scene index is cached
        "data.token_store",  # where the tokens are: what they are is the stage's token input
        "data.token_store_hash",
        "tokens.batch_size",  # scenes per encoder batch
        "tokens.rebuild",  # an action (encode again), not a property of the store
        "trainer._target_",
        "trainer.accelerator",  # every draw and the global batch are the same on any device count
        "trainer.devices",
        "trainer.num_nodes",
        "trainer.strategy",
        "trainer.sync_batchnorm",
        "trainer.deterministic",
        "trainer.log_every_n_steps",
        "trainer.enable_progress_bar",
    }
)


@dataclass(frozen=True)
class Reads:
    """The config a stage reads: ``paths`` (sections or leaves), minus ``unread`` leaves under them that the
    stage overrides (e.g. the test split, or the tokens of a stage that loads none)."""

    paths: tuple[str, ...]
    unread: tuple[str, ...] = ()

    def skipped(self) -> frozenset[str]:
        return NOT_KEYED | frozenset(self.unread)


TRAINING = ("trainer", "callbacks")  # what every training stage also reads: a callback may change what it trains


def training_reads(cfg: DictConfig) -> tuple[str, ...]:
    """``TRAINING``, and the ``debug`` preset where one is chosen (``conf/debug/``): its trainer settings
    (one batch, a few batches, overfitting, a profiler) change what is trained, so its entries get keys
    of their own, never reused by a normal run (a run without ``debug`` keys exactly as before)."""
    return (*TRAINING, "debug") if OmegaConf.select(cfg, "debug", default=None) is not None else TRAINING


# Lightning's callbacks that only watch a fit (which epoch a stage keeps is its own rule, not the checkpoint
# callback's); a callback class of one's own says so with ``observes_only = True``
OBSERVERS = frozenset(
    f"lightning.pytorch.callbacks.{name}"
    for name in (
        "ModelCheckpoint",
        "LearningRateMonitor",
        "TQDMProgressBar",
        "RichProgressBar",
        "ModelSummary",
        "RichModelSummary",
        "DeviceStatsMonitor",
        "Timer",
    )
)


def observing_callbacks(cfg: DictConfig) -> tuple[str, ...]:
    """The configured callbacks that only watch a fit (``OBSERVERS``, or a class with ``observes_only``):
    they are not keyed; any other callback is (early stopping, weight averaging, ... change what is trained)."""
    from hydra.utils import get_class

    out = []
    for name, spec in (OmegaConf.select(cfg, "callbacks") or {}).items():
        target = None if spec is None else OmegaConf.select(spec, "_target_", default=None)
        if target is None or target in OBSERVERS or getattr(get_class(str(target)), "observes_only", False):
            out.append(f"callbacks.{name}")
    return tuple(out)


def keyed(cfg: DictConfig, reads: Reads) -> dict[str, Any]:
    """``{path: value}`` of what ``reads`` names, resolved, without the leaves it skips."""
    skip = reads.skipped()
    return {path: _prune(plain(OmegaConf.select(cfg, path)), path, skip) for path in reads.paths}


def leaves(cfg: DictConfig, reads: Reads) -> list[str]:
    """Every keyed leaf (dotted path) under ``reads`` in ``cfg`` as composed (lists are leaves)."""
    skip = reads.skipped()
    out: list[str] = []
    for path in reads.paths:
        out += [p for p in _leaf_paths(OmegaConf.select(cfg, path), path) if not _under(p, skip)]
    return out


def _leaf_paths(node: Any, path: str) -> Iterable[str]:
    if OmegaConf.is_dict(node):
        for key in node:
            yield from _leaf_paths(node._get_node(key), f"{path}.{key}")
    else:
        yield path


def _under(path: str, skip: frozenset[str]) -> bool:
    return any(path == s or path.startswith(f"{s}.") for s in skip)


def _prune(value: Any, path: str, skip: frozenset[str]) -> Any:
    if not isinstance(value, dict):
        return value
    return {k: _prune(v, f"{path}.{k}", skip) for k, v in value.items() if not _under(f"{path}.{k}", skip)}
