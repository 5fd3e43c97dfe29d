"""Stage ``planner`` (Stage 2): train the rectified-flow planner on raw waypoints or Stage 1 latents."""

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
from walt.stages.tokenizer import tokenizer_entry
from walt.stages.tokens import tokens_entry
from walt.utils.config import plain
from walt.utils.io import atomic_write_json, atomic_write_pickle

log = logging.getLogger(__name__)
TARGETS = ("raw", "latent")


def uses_repa(cfg: DictConfig) -> bool:
    return float(OmegaConf.select(cfg, "planner.repa.weight", default=0.0) or 0.0) > 0


def planner_tokenizer(cfg: DictConfig) -> StageEntry | None:
    """The frozen Stage 1 tokenizer the planner uses: its target (latent) or REPA's teacher (repa)."""
    p = cfg.planner
    if p.target == "raw" and not uses_repa(cfg):
        return None
    objective = OmegaConf.select(cfg, "tokenizer.objective")
    if uses_repa(cfg) and (p.target != "raw" or objective != "jepa"):
        raise ValueError(
            f"REPA-Traj aligns a raw-target planner with the JEPA-Traj tokenizer "
            f"(planner.target={p.target!r}, tokenizer.objective={objective!r}); use experiment=repa"
        )
    if objective is None:
        raise ValueError("a latent planner needs a Stage 1 tokenizer: use experiment=ae, jepa or walt")
    return tokenizer_entry(cfg.paths.store, cfg)


def token_inputs(cfg: DictConfig) -> dict[str, str]:
    """What identifies the world-model tokens the planner is conditioned on."""
    if cfg.world_model.kind == "external":
        return {"token_store": str(cfg.data.token_store), "world_model": str(cfg.data.token_store_hash)}
    return {"tokens": tokens_entry(cfg.paths.store, cfg).hash}


def planner_key(cfg: DictConfig) -> tuple[dict, dict]:
    p = cfg.planner
    if p.target not in TARGETS:
        name = OmegaConf.select(cfg, "experiment_name")
        raise ValueError(
            f"experiment {name!r} has no Stage 2 planner (planner.target={p.target!r}); "
            "choose one of experiment=raw, ae, jepa, repa, walt, blind"
        )
    data = plain(cfg.data)
    key = {
        "target": p.target,
        "model": plain(p.model),
        "flow": plain(p.flow),
        "train": plain(p.train),
        "seed": int(cfg.seed),
        "data": {k: data[k] for k in (*SCENE_KEYS, "shuffle_tokens")},
    }
    if uses_repa(cfg):
        key["repa"] = plain(p.repa)
    inputs = token_inputs(cfg)
    tok = planner_tokenizer(cfg)
    if tok is not None:
        inputs["tokenizer"] = tok.hash
    return key, inputs


def planner_entry(store_root: str, cfg: DictConfig) -> StageEntry:
    key, inputs = planner_key(cfg)
    return StageStore(store_root).entry("planner", key, inputs)


def build_planner(cfg: DictConfig, cond_channels: int, cond_grid, tokenizer: dict | None):
    """The Stage 2 LightningModule for ``cfg.planner`` (condition width and grid from the token store)."""
    from walt.tasks.planner import LatentPlanner, REPATrajPlanner

    p = cfg.planner
    train = plain(p.train)
    model = plain(p.model) | {"cond_channels": int(cond_channels), "cond_grid": cond_grid}
    common = {
        "model": model,
        "tokenizer": tokenizer,
        "flow": plain(p.flow),
        "lr": train["lr"],
        "weight_decay": train["weight_decay"],
        "betas": tuple(train["betas"]),
        "warmup_steps": train["warmup_steps"],
        "schedule": train["schedule"],
        "seed": int(cfg.seed),
    }
    if uses_repa(cfg):
        return REPATrajPlanner(repa=plain(p.repa), **common)
    return LatentPlanner(target=p.target, **common)


def _train(cfg: DictConfig, work: Path, output_dir: Path) -> dict:
    import lightning as L
    import numpy as np
    import torch
    from lightning.pytorch.callbacks import LearningRateMonitor, ModelCheckpoint
    from lightning.pytorch.loggers import TensorBoardLogger

    from walt.models.tokenizer import load_tokenizer
    from walt.tasks.callbacks import DestroyProcessGroupAtExit, PlanFigures
    from walt.tasks.planner import open_loop_errors, plan_split

    p = cfg.planner
    train = plain(p.train)
    L.seed_everything(int(cfg.seed), workers=True)
    datamodule = instantiate(cfg.data, batch_size=train["batch_size"])
    datamodule.setup()  # here, so the main process knows the splits (spawned DDP ranks get a copy)
    if datamodule.token_source is None:
        raise ValueError("the planner is conditioned on world-model tokens: data.token_store is not set")
    source = datamodule.token_source
    tok_entry = planner_tokenizer(cfg)
    tok_path = tok_entry.path / "tokenizer.pt" if tok_entry is not None else None
    if tok_path is not None and not tok_path.is_file():
        raise FileNotFoundError(f"Stage 1 tokenizer {tok_path} is missing: run walt-train stage=tokenizer first")
    tok_cfg = load_tokenizer(tok_path).config_dict() if tok_path is not None else None
    task = build_planner(cfg, source.token_shape[-1], source.grid, tok_cfg)
    if tok_path is not None:
        task.load_stage1(tok_path)
    ckpt = ModelCheckpoint(dirpath=work / "checkpoints", save_last=True, save_top_k=0)
    name = OmegaConf.select(cfg, "experiment_name") or p.target
    trainer = instantiate(
        cfg.trainer,
        max_epochs=int(train["epochs"]),
        check_val_every_n_epoch=int(train["val_every"]),
        default_root_dir=str(work),
        logger=TensorBoardLogger(str(output_dir), name="tb", version=f"planner_{name}", default_hp_metric=False),
        callbacks=[ckpt, LearningRateMonitor(logging_interval="step"), PlanFigures(), DestroyProcessGroupAtExit()],
    )
    last = work / "checkpoints" / "last.ckpt"
    started = time.perf_counter()
    trainer.fit(task, datamodule, ckpt_path=str(last) if last.is_file() else None)
    if not trainer.is_global_zero:  # DDP ranks > 0 started by the launcher stop here
        return {}
    seconds = time.perf_counter() - started
    final = type(task).load_from_checkpoint(last, map_location="cpu")  # the last epoch (cosine to zero)
    n_train = len(datamodule.dataset("train"))
    result = {
        "target": p.target,
        "repa": uses_repa(cfg),
        "blind": bool(cfg.data.shuffle_tokens),
        "epochs": int(train["epochs"]),
        "train_seconds": round(seconds, 1),
        "train_scenes": n_train,
        "samples_per_second": round(n_train * int(train["epochs"]) / seconds, 1),
        "sampling_steps": int(final.flow.steps),
        "parameters": sum(q.numel() for q in final.net.parameters()),
        "condition_tokens": final.net.cfg.num_cond_tokens,
    }
    if "val" in datamodule.datasets:  # plans for every val scene, and their open-loop errors
        val = datamodule.dataset("val")
        started = time.perf_counter()
        progress = bool(OmegaConf.select(cfg, "trainer.enable_progress_bar", default=True))
        plans = plan_split(final, val, batch_size=int(train["eval_batch_size"]), progress=progress)
        plan_seconds = time.perf_counter() - started
        atomic_write_pickle(work / "predictions" / "val.pkl", plans)
        pred = torch.from_numpy(np.stack([plans[t] for t in val.index.tokens]))
        errors = open_loop_errors(pred, torch.from_numpy(val.index.arrays["trajectory"]))
        result |= {
            "val": {k: float(v) for k, v in errors.items()},
            "val_scenes": len(val),
            "plan_ms_per_scene": round(1e3 * plan_seconds / len(val), 3),
        }
    atomic_write_json(work / "metrics.json", result)
    return result


@register_stage(
    "planner",
    help="Stage 2: train the rectified-flow planner (raw waypoints, Stage 1 latents, REPA-Traj, blind)",
    order=60,
    applies=lambda cfg: OmegaConf.select(cfg, "planner.target") in TARGETS,
)
def run_planner(cfg: DictConfig, ctx: StageContext) -> dict[str, Any]:
    entry = planner_entry(cfg.paths.store, cfg)
    if not entry.is_complete():
        with entry.build() as work:
            _train(cfg, work, ctx.output_dir)
    metrics = json.loads((entry.path / "metrics.json").read_text())
    if "val" not in metrics:
        log.info("planner %s trained (no val split configured)", entry.hash)
        return {"path": str(entry.path), "hash": entry.hash}
    v = metrics["val"]
    log.info(
        "planner %s (%s): val ADE %.3f m, FDE %.3f m, L2 %s m",
        entry.hash,
        OmegaConf.select(cfg, "experiment_name") or metrics["target"],
        v["ade"],
        v["fde"],
        " / ".join(f"{v[f'l2_{s}s']:.2f}" for s in (1, 2, 3, 4)),
    )
    return {"path": str(entry.path), "hash": entry.hash, **{f"val_{k}": x for k, x in v.items()}}
