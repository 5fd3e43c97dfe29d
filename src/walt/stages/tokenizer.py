"""Stage ``tokenizer`` (Stage 1): train the dual-branch trajectory tokenizer for the experiment."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from walt.stages.data import SCENE_KEYS
from walt.stages.registry import StageContext, register_stage
from walt.stages.store import StageEntry, StageStore
from walt.utils.config import plain
from walt.utils.io import atomic_write_json

log = logging.getLogger(__name__)
OBJECTIVES = ("ae", "walt", "jepa")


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
    data = plain(cfg.data)
    key = {
        "objective": objective,
        "model": plain(t.model),
        "lambda_rec": t.lambda_rec,
        "train": plain(t.train),
        "seed": int(cfg.seed),
        "data": {k: data[k] for k in SCENE_KEYS},
    }
    inputs = {}
    if objective == "walt":
        key |= {"lambda_align": t.lambda_align, "align": plain(t.align)}
        inputs["world_model"] = str(data["token_store_hash"])
    if objective == "jepa":
        key["jepa"] = plain(t.jepa)
    return key, inputs


def tokenizer_entry(store_root: str, cfg: DictConfig) -> StageEntry:
    key, inputs = tokenizer_key(cfg)
    return StageStore(store_root).entry("tokenizer", key, inputs)


def build_task(cfg: DictConfig, teacher_channels: int | None = None):
    """The Stage 1 LightningModule of ``cfg.tokenizer`` (walt needs the world model's token width)."""
    from walt.tasks.tokenizer import JEPATrajPretraining, TokenizerPretraining

    t = cfg.tokenizer
    train = plain(t.train)
    common = {
        "model": plain(t.model),
        "lambda_rec": t.lambda_rec,
        "lr": train["lr"],
        "weight_decay": train["weight_decay"],
        "seed": int(cfg.seed),
    }
    if t.objective == "jepa":
        return JEPATrajPretraining(jepa=plain(t.jepa), global_batch=train["batch_size"], **common)
    align = t.objective == "walt"
    if align and teacher_channels is None:
        raise ValueError("walt's L_WALT needs the world model's token width (teacher_channels)")
    return TokenizerPretraining(
        lambda_align=t.lambda_align if align else 0.0,
        align=plain(t.align),
        teacher_channels=teacher_channels if align else None,
        **common,
    )


def _train(cfg: DictConfig, work: Path, output_dir: Path) -> dict:
    import lightning as L
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.loggers import TensorBoardLogger

    from walt.models.tokenizer import save_tokenizer
    from walt.tasks.callbacks import DestroyProcessGroupAtExit

    t = cfg.tokenizer
    train = plain(t.train)
    L.seed_everything(int(cfg.seed), workers=True)
    needs_tokens = t.objective == "walt"
    overrides = {"batch_size": train["batch_size"]}
    if not needs_tokens:
        overrides |= {"token_store": None, "token_store_hash": None}
    datamodule = instantiate(cfg.data, **overrides)
    datamodule.setup()  # here, so the main process knows the splits (spawned DDP ranks get a copy)
    teacher = int(datamodule.token_source.token_shape[-1]) if needs_tokens else None
    task = build_task(cfg, teacher)
    ckpt = ModelCheckpoint(dirpath=work / "checkpoints", save_last=True, save_top_k=0)
    trainer = instantiate(
        cfg.trainer,
        max_epochs=int(train["epochs"]),
        default_root_dir=str(work),
        logger=TensorBoardLogger(
            str(output_dir), name="tb", version=f"tokenizer_{t.objective}", default_hp_metric=False
        ),
        callbacks=[ckpt, DestroyProcessGroupAtExit()],
    )
    last = work / "checkpoints" / "last.ckpt"
    started = time.perf_counter()
    trainer.fit(task, datamodule, ckpt_path=str(last) if last.is_file() else None)
    if not trainer.is_global_zero:  # DDP ranks > 0 started by the launcher stop here
        return {}
    seconds = time.perf_counter() - started
    final = type(task).load_from_checkpoint(last, map_location="cpu")  # the last epoch (constant lr, no selection)
    save_tokenizer(work / "tokenizer.pt", final.tokenizer, {"objective": t.objective})
    if "val/ade" not in trainer.callback_metrics:  # resumed after the last epoch: nothing ran, so validate it
        trainer.validate(task, datamodule, ckpt_path=str(last))
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    result = {
        "objective": t.objective,
        "metrics": metrics,
        "epochs": int(train["epochs"]),
        "train_seconds": round(seconds, 1),
        "train_scenes": len(datamodule.datasets["train"]),
        "samples_per_second": round(len(datamodule.datasets["train"]) * int(train["epochs"]) / seconds, 1),
        "parameters": sum(p.numel() for p in final.parameters()),
    }
    atomic_write_json(work / "metrics.json", result)
    return result


@register_stage(
    "tokenizer",
    help="Stage 1: train the dual-branch trajectory tokenizer (ae, walt, jepa; repa reuses jepa's)",
    order=50,
    applies=lambda cfg: OmegaConf.select(cfg, "tokenizer.objective") in OBJECTIVES,
)
def run_tokenizer(cfg: DictConfig, ctx: StageContext) -> dict[str, Any]:
    entry = tokenizer_entry(cfg.paths.store, cfg)
    if not entry.is_complete():
        with entry.build() as work:
            _train(cfg, work, ctx.output_dir)
    metrics = json.loads((entry.path / "metrics.json").read_text())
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
