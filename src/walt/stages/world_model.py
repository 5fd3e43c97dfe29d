"""Stages ``world_model`` (pretrain the embedded BEV world model, then freeze it) and its BEV rasters."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from walt.stages.fit import ensure_built, fit_in_entry, write_metrics
from walt.stages.keys import Reads, keyed, observing_callbacks, training_reads
from walt.stages.registry import StageContext, register_stage
from walt.stages.store import EXPORTS, StageEntry, StageStore
from walt.stages.world import world_entry
from walt.utils.config import plain

log = logging.getLogger(__name__)


def privileged(cfg: DictConfig) -> tuple[str, ...]:
    """The dynamic layers whose future the world model's encoder sees (``world_model=privileged``,
    ours, a control); () for every other world model."""
    return tuple(OmegaConf.select(cfg, "world_model.privileged", default=None) or ())


def bev_entry(store_root: str, cfg: DictConfig) -> StageEntry:
    from walt.world_model.bev import Grid
    from walt.world_model.bev_cache import bev_key, future_splits

    world = world_entry(store_root, cfg.world)
    grid = Grid(**plain(cfg.world_model.grid))
    return StageStore(store_root).entry("bev", bev_key(world.hash, grid, future_splits(privileged(cfg))))


def world_model_reads(cfg: DictConfig) -> Reads:
    """Its own section (``world_model.seed`` included), the trainer and the callbacks that change training."""
    return Reads(("world_model", *training_reads(cfg)), observing_callbacks(cfg))


def world_model_entry(store_root: str, cfg: DictConfig) -> StageEntry:
    key = keyed(cfg, world_model_reads(cfg))
    return StageStore(store_root).entry("world_model", key, {"bev": bev_entry(store_root, cfg).hash})


def ensure_bev(cfg: DictConfig, ctx: StageContext) -> Path:
    """Render (once) the BEV rasters of every split of the embedded world; the future for train/val
    (the targets) and, for a privileged world model, for every split (its encoder's input)."""
    from walt.world_model.bev import Grid
    from walt.world_model.bev_cache import future_splits, render_split

    world = world_entry(cfg.paths.store, cfg.world)
    if not world.is_complete():
        raise FileNotFoundError(f"the embedded world {world.hash} is missing: run walt-synth (stage=world) first")
    entry = bev_entry(cfg.paths.store, cfg)
    if not entry.is_complete():
        datamodule = instantiate(cfg.data, token_store=None, token_store_hash=None)

        def make(work: Path) -> None:
            for name, split in datamodule.build_splits().items():
                render_split(
                    split.index,
                    world.path / "maps",
                    work,
                    name,
                    Grid(**plain(cfg.world_model.grid)),
                    future=name in future_splits(privileged(cfg)),
                    workers=int(cfg.world_model.workers),
                    progress=bool(cfg.world_model.progress),
                )

        entry.ensure(make)
    return entry.path


def model_config(cfg: DictConfig) -> dict:
    """``world_model.model`` with what the rasteriser, the privileged layers and the grid determine:
    input and output channels and the raster size."""
    from walt.world_model.bev import DYNAMIC, FUTURE, input_channels

    wm = cfg.world_model
    return plain(wm.model) | {
        "in_channels": input_channels(privileged(cfg)),
        "out_channels": len(DYNAMIC) * FUTURE,
        "raster": int(wm.grid.size),
    }


def _train(cfg: DictConfig, bev_dir: Path, work: Path) -> None:
    from walt.tasks.world_model import WorldModelPretraining
    from walt.world_model.bev_cache import BevArrays
    from walt.world_model.data import BevDataModule
    from walt.world_model.model import save_encoder

    wm = cfg.world_model

    def make_task():
        train = BevArrays(bev_dir, "train")
        data = BevDataModule(
            train,
            BevArrays(bev_dir, "val"),
            int(wm.train.batch_size),
            int(wm.seed),
            int(wm.num_workers),
            privileged=privileged(cfg),
        )
        return data, WorldModelPretraining(
            model=model_config(cfg), pos_weight=float(wm.pos_weight), optim=plain(wm.optim)
        )

    fitted = fit_in_entry(
        cfg,
        work,
        name="world_model",
        seed=int(wm.seed),
        train=wm.train,
        make_task=make_task,
        monitor="val/loss",
        compile=bool(wm.compile),
    )
    if fitted is None:
        return
    best = fitted.task
    save_encoder(work / EXPORTS["world_model"], best.net.encoder)
    write_metrics(
        fitted,
        wm.train.epochs,
        best_val_loss=_best_score(fitted.trainer.checkpoint_callback),
        final_metrics={k: float(v) for k, v in fitted.trainer.callback_metrics.items()},
        val_scenes=len(fitted.datamodule.dataset("val")),
        parameters=sum(p.numel() for p in best.net.parameters()),
    )


def _best_score(ckpt) -> float | None:
    """The monitored value of the best checkpoint (a spawned DDP run brings back only its path); ``None``
    where no checkpoint was kept (a debug fast_dev_run, which validates without checkpointing)."""
    import torch

    if ckpt.best_model_score is None and not ckpt.best_model_path:
        return None
    if ckpt.best_model_score is not None:
        return float(ckpt.best_model_score)
    state = torch.load(ckpt.best_model_path, map_location="cpu", weights_only=False)["callbacks"]
    return float(next(v["best_model_score"] for k, v in state.items() if k.startswith("ModelCheckpoint")))


@register_stage(
    "world_model",
    help="pretrain the embedded BEV world model on train (val selects the checkpoint), then freeze it",
    after=("data",),
    applies=lambda cfg: (
        OmegaConf.select(cfg, "world_model.kind") == "embedded" and OmegaConf.select(cfg, "world.kind") == "embedded"
    ),
    reads=world_model_reads,
)
def run_world_model(cfg: DictConfig, ctx: StageContext) -> dict[str, Any]:
    if cfg.world_model.kind != "embedded":
        raise ValueError(f"world_model.kind={cfg.world_model.kind}: an external world model is not trained here")
    bev_dir = ensure_bev(cfg, ctx)
    entry = world_model_entry(cfg.paths.store, cfg)
    metrics = ensure_built(entry, lambda work: _train(cfg, bev_dir, work), ctx.output_dir)
    if not metrics:
        return {}
    best = metrics["best_val_loss"]
    log.info("world model %s: best val loss %s", entry.hash, "none kept (debug)" if best is None else f"{best:.4f}")
    return {"path": str(entry.path), "hash": entry.hash, **{k: metrics[k] for k in ("best_val_loss", "parameters")}}
