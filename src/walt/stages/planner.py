"""Stage ``planner`` (Stage 2): train the rectified-flow planner on raw waypoints or Stage 1 latents."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from walt.experiments import EXPERIMENTS, TARGETS
from walt.stages.checkpoint import checkpoint_sha256, fine_tunes, given_checkpoint, initialise_from
from walt.stages.data import TRAINING_SPLITS, training_data_unread, training_datamodule
from walt.stages.fit import ensure_built, fit_in_entry, write_metrics
from walt.stages.keys import Reads, keyed, observing_callbacks, training_reads
from walt.stages.registry import StageContext, register_stage
from walt.stages.store import PREDICTIONS, StageEntry, StageStore
from walt.stages.tokenizer import tokenizer_entry
from walt.stages.tokens import token_inputs
from walt.utils.config import plain
from walt.utils.io import atomic_write_pickle

log = logging.getLogger(__name__)


def uses_repa(cfg: DictConfig) -> bool:
    """Whether the planner's objective has REPA-Traj (its ``planner.repa`` section: the repa objective)."""
    return OmegaConf.select(cfg, "planner.repa", default=None) is not None


def planner_tokenizer(cfg: DictConfig) -> StageEntry | None:
    """The frozen Stage 1 tokenizer the planner uses: its target (latent) or REPA's teacher (repa)."""
    if cfg.planner.target == "raw" and not uses_repa(cfg):
        return None
    if OmegaConf.select(cfg, "tokenizer.objective") is None:
        raise ValueError(
            "a latent or REPA-Traj planner needs a Stage 1 tokenizer: use experiment=ae, jepa, walt or repa"
        )
    return tokenizer_entry(cfg.paths.store, cfg)


def planner_reads(cfg: DictConfig) -> Reads:
    """Stage 2 reads the seed, its own section, the trainer and the data, tokens included."""
    unread = training_data_unread(cfg, tokens=True) + observing_callbacks(cfg)
    return Reads(("seed", "planner", *training_reads(cfg), "data"), unread)


def planner_key(cfg: DictConfig) -> tuple[dict, dict]:
    if cfg.planner.target not in TARGETS:
        name = OmegaConf.select(cfg, "experiment_name")
        raise ValueError(
            f"experiment {name!r} has no Stage 2 planner (planner.target={cfg.planner.target!r}); "
            f"choose one of experiment={', '.join(EXPERIMENTS)}"
        )
    inputs = token_inputs(cfg, TRAINING_SPLITS)
    tok = planner_tokenizer(cfg)
    if tok is not None:
        inputs["tokenizer"] = tok.hash
    if fine_tunes(cfg):  # ckpt_path: the planner starts from that file's weights
        inputs["init"] = checkpoint_sha256(given_checkpoint(cfg))
    return keyed(cfg, planner_reads(cfg)), inputs


def planner_entry(store_root: str, cfg: DictConfig) -> StageEntry:
    key, inputs = planner_key(cfg)
    return StageStore(store_root).entry("planner", key, inputs)


def build_planner(cfg: DictConfig, cond_channels: int, cond_grid, tokenizer: dict | None):
    """The Stage 2 task for ``cfg.planner`` (its class is ``planner.task``; condition width and grid from the
    token store; ``tokenizer``: the frozen Stage 1 tokenizer's spec)."""
    from hydra.utils import get_class

    p = cfg.planner
    return get_class(str(p.task))(
        target=p.target,
        model=plain(p.model) | {"cond_channels": int(cond_channels), "cond_grid": cond_grid},
        flow=plain(p.flow),
        optim=plain(p.optim),
        seed=int(cfg.seed),
        tokenizer=tokenizer,
        **({"repa": plain(p.repa)} if uses_repa(cfg) else {}),
    )


def _train(cfg: DictConfig, work: Path) -> None:
    import numpy as np
    import torch

    from walt.models.tokenizer import load_tokenizer, tokenizer_spec
    from walt.tasks.callbacks import PlanFigures
    from walt.tasks.planner import open_loop_errors, plan_split

    p = cfg.planner
    tok_entry = planner_tokenizer(cfg)
    tok_path = tok_entry.export if tok_entry is not None else None
    if tok_path is not None and not tok_path.is_file():
        raise FileNotFoundError(f"Stage 1 tokenizer {tok_path} is missing: run walt-train stage=tokenizer first")

    def make_task():
        datamodule = training_datamodule(cfg, True, batch_size=int(p.train.batch_size))
        datamodule.setup()  # here, so the main process knows the splits (spawned DDP ranks get a copy)
        if datamodule.token_source is None:
            raise ValueError("the planner is conditioned on world-model tokens: data.token_store is not set")
        source = datamodule.token_source
        tok_spec = tokenizer_spec(load_tokenizer(tok_path)) if tok_path is not None else None
        task = build_planner(cfg, source.token_shape[-1], source.grid, tok_spec)
        if tok_path is not None:
            task.load_stage1(tok_path)
        if fine_tunes(cfg):
            initialise_from(task, given_checkpoint(cfg))
        return datamodule, task

    name = f"planner_{OmegaConf.select(cfg, 'experiment_name') or p.target}"
    fitted = fit_in_entry(
        cfg,
        work,
        name=name,
        seed=int(cfg.seed),
        train=p.train,
        make_task=make_task,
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
    reads=planner_reads,
)
def run_planner(cfg: DictConfig, ctx: StageContext) -> dict[str, Any]:
    entry = planner_entry(cfg.paths.store, cfg)
    metrics = ensure_built(entry, lambda work: _train(cfg, work), ctx.output_dir)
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
