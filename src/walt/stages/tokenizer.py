"""Stage ``tokenizer`` (Stage 1): train the dual-branch trajectory tokenizer for the experiment."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from walt.models.terms import reads_tokens
from walt.stages.data import TRAINING_SPLITS, training_data_unread, training_datamodule
from walt.stages.fit import ensure_built, fit_in_entry, write_metrics
from walt.stages.keys import Reads, keyed, observing_callbacks, training_reads
from walt.stages.registry import StageContext, register_stage
from walt.stages.store import EXPORTS, StageEntry, StageStore
from walt.stages.tokens import token_inputs
from walt.utils.config import plain

log = logging.getLogger(__name__)


def term_classes(cfg: DictConfig) -> list[type]:
    """The classes of the Stage 1 objective's loss terms (``tokenizer.terms``)."""
    from hydra.utils import get_class

    return [get_class(str(spec._target_)) for spec in (OmegaConf.select(cfg, "tokenizer.terms") or {}).values()]


def tokenizer_reads_tokens(cfg: DictConfig) -> bool:
    """Whether the objective reads the world model's tokens (a term needs ``wm_tokens``: L_WALT)."""
    return reads_tokens(term_classes(cfg))


def tokenizer_reads(cfg: DictConfig) -> Reads:
    """Stage 1 reads the seed, its own section, the trainer and the data (the tokens only if a term needs them)."""
    unread = training_data_unread(cfg, tokenizer_reads_tokens(cfg)) + observing_callbacks(cfg)
    return Reads(("seed", "tokenizer", *training_reads(cfg), "data"), unread)


def tokenizer_key(cfg: DictConfig) -> tuple[dict, dict]:
    """What determines the trained tokenizer, and the stage outputs it consumes."""
    if OmegaConf.select(cfg, "tokenizer.objective") is None:
        name = OmegaConf.select(cfg, "experiment_name")
        raise ValueError(
            f"experiment {name!r} has no Stage 1 tokenizer (no tokenizer objective); Stage 1 runs for experiments "
            "with one (ae, walt, jepa; repa reuses jepa's)"
        )
    inputs = token_inputs(cfg, TRAINING_SPLITS) if tokenizer_reads_tokens(cfg) else {}
    return keyed(cfg, tokenizer_reads(cfg)), inputs


def tokenizer_entry(store_root: str, cfg: DictConfig) -> StageEntry:
    key, inputs = tokenizer_key(cfg)
    return StageStore(store_root).entry("tokenizer", key, inputs)


RECONSTRUCTION = ("lambda_rec", "rec_loss", "lambda_kinematics")  # the tokenizer section's L_rec settings


def build_task(cfg: DictConfig, teacher_shape: tuple[int, int] | None = None):
    """The Stage 1 task of ``cfg.tokenizer`` (its class is ``tokenizer.task``); ``teacher_shape``: the world
    model's token shape (M, d_w), for terms that read the tokens."""
    from hydra.utils import get_class

    t = cfg.tokenizer
    return get_class(str(t.task))(
        model=plain(t.model),
        terms=plain(t.terms),
        reconstruction={k: plain(t[k]) for k in RECONSTRUCTION},
        optim=plain(t.optim),
        seed=int(cfg.seed),
        global_batch=int(t.train.batch_size),
        teacher_shape=tuple(teacher_shape) if teacher_shape is not None else None,
    )


def weight_averaging(decay: float | None) -> tuple:
    """Lightning's EMA of the weights (ours, beyond the paper), updated after every optimiser step: val
    metrics are the average's, and the checkpoint's (so the exported tokenizer's) weights are the average."""
    if decay is None:
        return ()
    from lightning.pytorch.callbacks import EMAWeightAveraging

    return (EMAWeightAveraging(decay=float(decay), use_buffers=False),)  # buffers: the train statistics, exact


def _train(cfg: DictConfig, work: Path) -> None:
    from walt.models.tokenizer import save_tokenizer

    t = cfg.tokenizer
    tokens = tokenizer_reads_tokens(cfg)

    def make_task():
        batches = {"batch_size": int(t.train.batch_size), "group_size": int(t.train.group_size)}
        datamodule = training_datamodule(cfg, tokens, **batches)
        datamodule.setup()  # here, so the main process knows the splits (spawned DDP ranks get a copy)
        teacher = tuple(datamodule.token_source.token_shape) if tokens else None
        return datamodule, build_task(cfg, teacher)

    name = f"tokenizer_{t.objective}"
    fitted = fit_in_entry(
        cfg,
        work,
        name=name,
        seed=int(cfg.seed),
        train=t.train,
        make_task=make_task,
        extra_callbacks=weight_averaging(t.ema_decay),
        compile=bool(t.compile),
    )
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
    applies=lambda cfg: OmegaConf.select(cfg, "tokenizer.objective") is not None,
    reads=tokenizer_reads,
)
def run_tokenizer(cfg: DictConfig, ctx: StageContext) -> dict[str, Any]:
    entry = tokenizer_entry(cfg.paths.store, cfg)
    metrics = ensure_built(entry, lambda work: _train(cfg, work), ctx.output_dir)
    if not metrics:
        return {}
    m = metrics["metrics"]
    if "val/ade" in m:
        log.info(
            "tokenizer %s (%s): val ADE %.3f m, FDE %.3f m, heading %.2f deg",
            entry.hash,
            metrics["objective"],
            m["val/ade"],
            m["val/fde"],
            m["val/heading_deg"],
        )
    else:
        log.info("tokenizer %s (%s) trained (no val split configured)", entry.hash, metrics["objective"])
    return {
        "path": str(entry.path),
        "hash": entry.hash,
        "objective": metrics["objective"],
        **{k.replace("/", "_"): v for k, v in m.items() if k.startswith("val/")},
    }
