"""Stage ``tokenizer`` (Stage 1): train the dual-branch trajectory tokenizer for the experiment."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from walt.experiments import OBJECTIVES
from walt.stages.data import TRAINING_SPLITS, training_data_key, training_datamodule
from walt.stages.fit import ensure_built, fit_in_entry, numerics, write_metrics
from walt.stages.registry import StageContext, register_stage
from walt.stages.store import EXPORTS, StageEntry, StageStore
from walt.stages.tokens import token_inputs
from walt.utils.config import plain

log = logging.getLogger(__name__)


def tokenizer_key(cfg: DictConfig) -> tuple[dict, dict]:
    """What determines the trained tokenizer, and the stage outputs it consumes."""
    t = cfg.tokenizer
    objective = t.objective
    if objective not in OBJECTIVES:
        name = OmegaConf.select(cfg, "experiment_name")
        raise ValueError(
            f"experiment {name!r} has no Stage 1 tokenizer (tokenizer.objective={objective!r}); "
            f"Stage 1 runs for experiments ae, walt, jepa (and repa, which reuses jepa's)"
        )
    key = {
        "objective": objective,
        "model": plain(t.model),
        "lambda_rec": t.lambda_rec,
        "rec_loss": t.rec_loss,
        "lambda_kinematics": t.lambda_kinematics,
        "optim": plain(t.optim),
        "train": plain(t.train),
        "seed": int(cfg.seed),
        "trainer": numerics(cfg),
        "data": training_data_key(cfg),
    }
    inputs = {}
    if objective == "walt":  # the only objective that reads tokens, so the only one blind ones change
        key |= {
            "lambda_align": t.lambda_align,
            "align": plain(t.align),
            "data": training_data_key(cfg, "shuffle_tokens"),
        }
        inputs |= token_inputs(cfg, TRAINING_SPLITS)
    if objective == "jepa":
        key["jepa"] = plain(t.jepa)
    return key, inputs


def tokenizer_entry(store_root: str, cfg: DictConfig) -> StageEntry:
    key, inputs = tokenizer_key(cfg)
    return StageStore(store_root).entry("tokenizer", key, inputs)


def build_task(cfg: DictConfig, teacher_shape: tuple[int, int] | None = None):
    """The Stage 1 task of ``cfg.tokenizer`` (walt needs the world model's token shape (M, d_w))."""
    from walt.tasks.tokenizer import TokenizerTask

    t = cfg.tokenizer
    loss = {k: plain(t[k]) for k in ("lambda_rec", "lambda_align", "align", "jepa", "rec_loss", "lambda_kinematics")}
    walt = t.objective == "walt" and teacher_shape is not None
    return TokenizerTask(
        model=plain(t.model),
        objective=t.objective,
        loss=loss,
        optim=plain(t.optim),
        seed=int(cfg.seed),
        teacher_channels=int(teacher_shape[1]) if walt else None,
        teacher_tokens=int(teacher_shape[0]) if walt else None,
        global_batch=int(t.train.batch_size),
    )


def _train(cfg: DictConfig, work: Path) -> None:
    from walt.models.tokenizer import save_tokenizer

    t = cfg.tokenizer
    needs_tokens = t.objective == "walt"

    def build():
        overrides = {"batch_size": int(t.train.batch_size), "group_size": int(t.train.group_size)}
        if not needs_tokens:
            overrides |= {"token_store": None, "token_store_hash": None}
        datamodule = training_datamodule(cfg, **overrides)
        datamodule.setup()  # here, so the main process knows the splits (spawned DDP ranks get a copy)
        teacher = tuple(datamodule.token_source.token_shape) if needs_tokens else None
        return datamodule, build_task(cfg, teacher)

    name = f"tokenizer_{t.objective}"
    fitted = fit_in_entry(cfg, work, name=name, seed=int(cfg.seed), train=t.train, build=build, compile=bool(t.compile))
    if fitted is None:
        return
    save_tokenizer(work / EXPORTS["tokenizer"], fitted.task.tokenizer, {"objective": t.objective})
    trainer = fitted.trainer
    validates = fitted.datamodule.has_split("val")
    if validates and "val/ade" not in trainer.callback_metrics:  # resumed after the last epoch: validate it
        trainer.validate(fitted.task, fitted.datamodule)
    write_metrics(
        fitted,
        t.train.epochs,
        objective=t.objective,
        metrics={k: float(v) for k, v in trainer.callback_metrics.items()},
        parameters=sum(p.numel() for p in fitted.task.parameters()),
    )


@register_stage(
    "tokenizer",
    help="Stage 1: train the dual-branch trajectory tokenizer (ae, walt, jepa; repa reuses jepa's)",
    after=("tokens",),
    applies=lambda cfg: OmegaConf.select(cfg, "tokenizer.objective") in OBJECTIVES,
)
def run_tokenizer(cfg: DictConfig, ctx: StageContext) -> dict[str, Any]:
    entry = tokenizer_entry(cfg.paths.store, cfg)
    metrics = ensure_built(entry, lambda work: _train(cfg, work))
    if not metrics:
        return {}
    m = metrics["metrics"]
    log.info(
        "tokenizer %s (%s): val ADE %.3f m, FDE %.3f m, heading %.2f deg",
        entry.hash,
        metrics["objective"],
        m.get("val/ade", float("nan")),
        m.get("val/fde", float("nan")),
        m.get("val/heading_deg", float("nan")),
    )
    return {
        "path": str(entry.path),
        "hash": entry.hash,
        "objective": metrics["objective"],
        **{k.replace("/", "_"): v for k, v in m.items() if k.startswith("val/")},
    }
