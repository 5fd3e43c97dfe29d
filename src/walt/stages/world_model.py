"""Stages ``world_model`` (pretrain the embedded BEV world model, then freeze it) and its BEV rasters."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from walt.stages.registry import StageContext, register_stage
from walt.stages.store import StageEntry, StageStore
from walt.stages.world import world_entry
from walt.utils.config import plain
from walt.utils.io import atomic_write_json

log = logging.getLogger(__name__)


def bev_entry(store_root: str, cfg: DictConfig) -> StageEntry:
    from walt.world_model.bev import Grid
    from walt.world_model.bev_cache import bev_key

    world = world_entry(store_root, cfg.world)
    return StageStore(store_root).entry("bev", bev_key(world.hash, Grid(**plain(cfg.world_model.grid))))


def world_model_entry(store_root: str, cfg: DictConfig) -> StageEntry:
    wm = cfg.world_model
    key = {"name": wm.name, "model": plain(wm.model), "train": plain(wm.train), "seed": int(wm.seed)}
    return StageStore(store_root).entry("world_model", key, {"bev": bev_entry(store_root, cfg).hash})


def ensure_bev(cfg: DictConfig, ctx: StageContext) -> Path:
    """Render (once) the BEV rasters of every split of the embedded world; future targets for train/val."""
    from walt.world_model.bev import Grid
    from walt.world_model.bev_cache import render_split

    world = world_entry(cfg.paths.store, cfg.world)
    if not world.is_complete():
        raise FileNotFoundError(f"the embedded world {world.hash} is missing: run walt-synth (stage=world) first")
    entry = bev_entry(cfg.paths.store, cfg)
    if not entry.is_complete():
        datamodule = instantiate(cfg.data, token_store=None, token_store_hash=None)
        with entry.build() as work:
            for name, split in datamodule.build_splits().items():
                render_split(
                    split.index,
                    world.path / "maps",
                    work,
                    name,
                    Grid(**plain(cfg.world_model.grid)),
                    future=name in ("train", "val"),
                    workers=int(cfg.world_model.workers),
                    progress=bool(cfg.world_model.progress),
                )
    return entry.path


def _train(cfg: DictConfig, bev_dir: Path, work: Path, output_dir: Path) -> dict:
    import lightning as L
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.loggers import TensorBoardLogger

    from walt.tasks.callbacks import DestroyProcessGroupAtExit
    from walt.tasks.world_model import WorldModelPretraining
    from walt.world_model.bev_cache import BevArrays
    from walt.world_model.data import BevDataModule
    from walt.world_model.model import save_encoder

    wm = cfg.world_model
    L.seed_everything(int(wm.seed), workers=True)
    train = plain(wm.train)
    data = BevDataModule(
        BevArrays(bev_dir, "train"), BevArrays(bev_dir, "val"), train["batch_size"], int(wm.seed), int(wm.num_workers)
    )
    task = WorldModelPretraining(
        model=plain(wm.model),
        lr=train["lr"],
        weight_decay=train["weight_decay"],
        pos_weight=train["pos_weight"],
        warmup_steps=train["warmup_steps"],
    )
    ckpt = ModelCheckpoint(
        dirpath=work / "checkpoints",
        filename="best",
        monitor="val/loss",
        mode="min",
        save_top_k=1,
        save_last=True,
        auto_insert_metric_name=False,
    )
    trainer = instantiate(
        cfg.trainer,
        max_epochs=int(train["epochs"]),
        default_root_dir=str(work),
        logger=TensorBoardLogger(str(output_dir), name="tb", version="world_model", default_hp_metric=False),
        callbacks=[ckpt, DestroyProcessGroupAtExit()],
    )
    last = work / "checkpoints" / "last.ckpt"
    started = time.perf_counter()
    trainer.fit(task, data, ckpt_path=str(last) if last.is_file() else None)
    if not trainer.is_global_zero:  # DDP ranks > 0 started by the launcher stop here
        return {}
    best = WorldModelPretraining.load_from_checkpoint(ckpt.best_model_path, map_location="cpu")
    save_encoder(work / "encoder.pt", best.net.encoder)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    result = {
        "best_val_loss": _best_score(ckpt),
        "final_metrics": metrics,
        "epochs": int(train["epochs"]),
        "train_seconds": round(time.perf_counter() - started, 1),
        "train_scenes": len(data.train_set),
        "val_scenes": len(data.val_set),
        "parameters": sum(p.numel() for p in best.net.parameters()),
    }
    atomic_write_json(work / "metrics.json", result)
    return result


def _best_score(ckpt) -> float:
    """The monitored value of the best checkpoint (a spawned DDP run brings back only its path)."""
    import torch

    if ckpt.best_model_score is not None:
        return float(ckpt.best_model_score)
    state = torch.load(ckpt.best_model_path, map_location="cpu", weights_only=False)["callbacks"]
    return float(next(v["best_model_score"] for k, v in state.items() if k.startswith("ModelCheckpoint")))


@register_stage(
    "world_model",
    help="pretrain the embedded BEV world model on train (val selects the checkpoint), then freeze it",
    order=30,
    applies=lambda cfg: OmegaConf.select(cfg, "world_model.kind") == "embedded",
)
def run_world_model(cfg: DictConfig, ctx: StageContext) -> dict[str, Any]:
    if cfg.world_model.kind != "embedded":
        raise ValueError(f"world_model.kind={cfg.world_model.kind}: an external world model is not trained here")
    bev_dir = ensure_bev(cfg, ctx)
    entry = world_model_entry(cfg.paths.store, cfg)
    if not entry.is_complete():
        with entry.build() as work:
            _train(cfg, bev_dir, work, ctx.output_dir)
    metrics = json.loads((entry.path / "metrics.json").read_text())
    log.info("world model %s: best val loss %.4f", entry.hash, metrics["best_val_loss"])
    return {"path": str(entry.path), "hash": entry.hash, **{k: metrics[k] for k in ("best_val_loss", "parameters")}}
