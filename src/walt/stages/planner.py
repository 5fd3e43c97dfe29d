"""Stage ``planner`` (Stage 2): train the rectified-flow planner on raw waypoints or Stage 1 latents."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from walt.experiments import EXPERIMENTS, TARGETS, repa_problem
from walt.stages.data import TRAINING_SPLITS, training_data_key, training_datamodule
from walt.stages.fit import ensure_built, fit_in_entry, numerics, write_metrics
from walt.stages.registry import StageContext, register_stage
from walt.stages.store import PREDICTIONS, StageEntry, StageStore
from walt.stages.tokenizer import tokenizer_entry
from walt.stages.tokens import token_inputs
from walt.utils.config import plain
from walt.utils.io import atomic_write_pickle

log = logging.getLogger(__name__)


def uses_repa(cfg: DictConfig) -> bool:
    return float(OmegaConf.select(cfg, "planner.repa.weight", default=0.0) or 0.0) > 0


def planner_tokenizer(cfg: DictConfig) -> StageEntry | None:
    """The frozen Stage 1 tokenizer the planner uses: its target (latent) or REPA's teacher (repa)."""
    p = cfg.planner
    if p.target == "raw" and not uses_repa(cfg):
        return None
    objective = OmegaConf.select(cfg, "tokenizer.objective")
    if uses_repa(cfg) and (problem := repa_problem(p.target, objective)):
        raise ValueError(problem)
    if objective is None:
        raise ValueError("a latent planner needs a Stage 1 tokenizer: use experiment=ae, jepa or walt")
    return tokenizer_entry(cfg.paths.store, cfg)


def planner_key(cfg: DictConfig) -> tuple[dict, dict]:
    p = cfg.planner
    if p.target not in TARGETS:
        name = OmegaConf.select(cfg, "experiment_name")
        raise ValueError(
            f"experiment {name!r} has no Stage 2 planner (planner.target={p.target!r}); "
            f"choose one of experiment={', '.join(EXPERIMENTS)}"
        )
    key = {
        "target": p.target,
        "model": plain(p.model),
        "flow": plain(p.flow),
        "optim": plain(p.optim),
        "train": plain(p.train),
        "seed": int(cfg.seed),
        "trainer": numerics(cfg),
        "data": training_data_key(cfg, "shuffle_tokens"),
    }
    if uses_repa(cfg):
        key["repa"] = plain(p.repa)
    inputs = token_inputs(cfg, TRAINING_SPLITS)
    tok = planner_tokenizer(cfg)
    if tok is not None:
        inputs["tokenizer"] = tok.hash
    return key, inputs


def planner_entry(store_root: str, cfg: DictConfig) -> StageEntry:
    key, inputs = planner_key(cfg)
    return StageStore(store_root).entry("planner", key, inputs)


def build_planner(cfg: DictConfig, cond_channels: int, cond_grid, tokenizer: dict | None):
    """The Stage 2 task for ``cfg.planner`` (condition width and grid from the token store)."""
    from walt.tasks.planner import PlannerTask

    p = cfg.planner
    return PlannerTask(
        target=p.target,
        model=plain(p.model) | {"cond_channels": int(cond_channels), "cond_grid": cond_grid},
        flow=plain(p.flow),
        repa=plain(p.repa),
        optim=plain(p.optim),
        seed=int(cfg.seed),
        tokenizer=tokenizer,
    )


def _train(cfg: DictConfig, work: Path) -> None:
    import numpy as np
    import torch

    from walt.models.tokenizer import load_tokenizer
    from walt.tasks.callbacks import PlanFigures
    from walt.tasks.planner import open_loop_errors, plan_split

    p = cfg.planner
    tok_entry = planner_tokenizer(cfg)
    tok_path = tok_entry.export if tok_entry is not None else None
    if tok_path is not None and not tok_path.is_file():
        raise FileNotFoundError(f"Stage 1 tokenizer {tok_path} is missing: run walt-train stage=tokenizer first")

    def build():
        datamodule = training_datamodule(cfg, batch_size=int(p.train.batch_size))
        datamodule.setup()  # here, so the main process knows the splits (spawned DDP ranks get a copy)
        if datamodule.token_source is None:
            raise ValueError("the planner is conditioned on world-model tokens: data.token_store is not set")
        source = datamodule.token_source
        tok_cfg = load_tokenizer(tok_path).config_dict() if tok_path is not None else None
        task = build_planner(cfg, source.token_shape[-1], source.grid, tok_cfg)
        if tok_path is not None:
            task.load_stage1(tok_path)
        return datamodule, task

    name = f"planner_{OmegaConf.select(cfg, 'experiment_name') or p.target}"
    fitted = fit_in_entry(
        cfg,
        work,
        name=name,
        seed=int(cfg.seed),
        train=p.train,
        build=build,
        extra_callbacks=(PlanFigures(),),
        compile=bool(p.compile),
    )
    if fitted is None:
        return
    final, datamodule = fitted.task, fitted.datamodule  # the last epoch (cosine to zero)
    result = {
        "target": p.target,
        "repa": uses_repa(cfg),
        "blind": bool(cfg.data.shuffle_tokens),
        "sampling_steps": int(final.flow.steps),
        "parameters": sum(q.numel() for q in final.net.parameters()),
        "condition_tokens": final.net.cfg.num_cond_tokens,
    }
    if "val" in datamodule.datasets:  # plans for every val scene, and their open-loop errors
        val = datamodule.dataset("val")
        started = time.perf_counter()
        progress = bool(OmegaConf.select(cfg, "trainer.enable_progress_bar", default=True))
        plans = plan_split(final, val, batch_size=int(p.train.eval_batch_size), progress=progress)
        plan_seconds = time.perf_counter() - started
        atomic_write_pickle(work / PREDICTIONS / "val.pkl", plans)
        pred = torch.from_numpy(np.stack([plans[t] for t in val.index.tokens]))
        errors = open_loop_errors(pred, torch.from_numpy(val.index.arrays["trajectory"]))
        result |= {
            "val": {k: float(v) for k, v in errors.items()},
            "val_scenes": len(val),
            "plan_ms_per_scene": round(1e3 * plan_seconds / len(val), 3),
        }
    write_metrics(fitted, p.train.epochs, **result)


@register_stage(
    "planner",
    help="Stage 2: train the rectified-flow planner (raw waypoints, Stage 1 latents, REPA-Traj, blind)",
    after=("tokenizer", "tokens"),
    applies=lambda cfg: OmegaConf.select(cfg, "planner.target") in TARGETS,
)
def run_planner(cfg: DictConfig, ctx: StageContext) -> dict[str, Any]:
    entry = planner_entry(cfg.paths.store, cfg)
    metrics = ensure_built(entry, lambda work: _train(cfg, work))
    if not metrics:
        return {}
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
