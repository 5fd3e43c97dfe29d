"""Stage ``plan``: the trained planner's plans for one split, with their open-loop errors; no scoring.

Any configured split with world-model tokens can be planned (``plan.split``): the embedded test
split, navtest, a private test set. The plans are kept in the stage store (``plans.npz``: the
format ``walt.navsim_agent`` reads in navsim's environment) and copied into the run folder; the
``eval`` stage scores these same plans where a metric cache exists.
"""

from __future__ import annotations

import logging
import shutil
import time
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from walt.experiments import TARGETS
from walt.stages.checkpoint import checkpoint_sha256, given_checkpoint, load_planner, plans_with_checkpoint
from walt.stages.data import NOT_SCENES, only_splits
from walt.stages.keys import Reads, keyed
from walt.stages.registry import StageContext, register_stage
from walt.stages.store import METRICS, StageEntry, StageStore
from walt.utils.config import ConfigError
from walt.utils.io import atomic_write_json

log = logging.getLogger(__name__)
PLANS = "plans.npz"  # tokens (N,) str, poses (N, 8, 3) float64 (walt.eval.predictions.save_plans_npz)
ADAPTER = "navsim.agents.walt_navsim_agent"  # where docs/evaluation.md copies walt/navsim_agent.py


def _split_config(cfg: DictConfig, split: str) -> DictConfig:
    spec = OmegaConf.select(cfg, f"data.splits.{split}", default=None)
    if spec is None:
        configured = [k for k, v in cfg.data.splits.items() if v is not None]
        raise ConfigError(
            f"plan.split={split!r} is not a configured split (data.splits has {', '.join(configured)}); "
            f"point one at the logs to plan, e.g. data.splits.test.logs_dir=<dir> data.splits.test.tokens=<filter>"
        )
    return spec


def plan_entry(cfg: DictConfig, split: str) -> StageEntry:
    """The plans of ``split`` by this experiment's planner: keyed by the split's scenes and the planner."""
    from walt.stages.planner import planner_entry
    from walt.stages.tokens import token_inputs

    scenes = keyed(cfg, Reads(("data",), ("data.splits", *NOT_SCENES)))["data"]  # the split's: below
    key = {
        "split": split,
        "scenes": OmegaConf.to_container(_split_config(cfg, split), resolve=True) | scenes,
        "noise": str(cfg.plan.noise),
    }
    if plans_with_checkpoint(cfg):  # ckpt_path: the planner is that file
        planner = {"planner_checkpoint": checkpoint_sha256(given_checkpoint(cfg))}
    else:
        planner = {"planner": planner_entry(cfg.paths.store, cfg).hash}
    inputs = planner | token_inputs(cfg, (split,))
    return StageStore(cfg.paths.store).entry("plan", key, inputs)


def build_plans(cfg: DictConfig, split: str) -> StageEntry:
    """Plan every scene of ``split`` (once; the store keeps the result) and measure the open-loop errors."""
    import numpy as np
    import torch
    from hydra.utils import instantiate

    from walt.eval.predictions import save_plans_npz
    from walt.stages.planner import planner_entry
    from walt.tasks.base import load_task
    from walt.tasks.planner import open_loop_errors, plan_split

    entry = plan_entry(cfg, split)
    if entry.is_complete():
        return entry
    if plans_with_checkpoint(cfg):
        task = load_planner(given_checkpoint(cfg))
    else:
        ckpt = planner_entry(cfg.paths.store, cfg).checkpoint
        if not ckpt.is_file():
            raise FileNotFoundError(
                f"{ckpt}: the planner of this experiment is not trained; run walt-train stage=planner"
            )
        task = load_task(ckpt, map_location="cpu")
    datamodule = instantiate(cfg.data, splits=only_splits(cfg, split))
    datamodule.setup()
    dataset = datamodule.dataset(split)

    def make(work: Path) -> None:
        started = time.perf_counter()
        plans = plan_split(task, dataset, int(cfg.plan.batch_size), bool(cfg.plan.progress), str(cfg.plan.noise))
        seconds = time.perf_counter() - started
        save_plans_npz(plans, work / PLANS)
        pred = torch.from_numpy(np.stack([plans[t] for t in dataset.index.tokens]))
        errors = open_loop_errors(pred, torch.from_numpy(dataset.index.arrays["trajectory"]))
        atomic_write_json(
            work / METRICS,
            {
                "split": split,
                "scenes": len(dataset),
                "open_loop": {k: float(v) for k, v in errors.items()},
                "plan_ms_per_scene": round(1e3 * seconds / max(len(dataset), 1), 3),
            },
        )

    return entry.ensure(make)


def adapter_commands(plans: Path) -> str:
    """How navsim's environment scores and submits ``plans`` (docs/evaluation.md)."""
    return (
        f"python -m {ADAPTER} config {plans} > $NAVSIM_DEVKIT_ROOT/navsim/planning/script/config/common/agent/"
        f"walt_plans.yaml, then run_pdm_score(_one_stage).py agent=walt_plans; a submission: python -m {ADAPTER} "
        f"submission {plans} submission.pkl --version v1|v2 --team-name ... (docs/evaluation.md)"
    )


def export_submission(cfg: DictConfig, plans_file: Path) -> Path | None:
    """``plan.export.path``: navsim's submission pickle of the plans where navsim's devkit imports here
    (navsim pins its own Python and numpy, so usually it does not: then the adapter writes it)."""
    from walt.eval.export import devkit_available, write_submission
    from walt.eval.predictions import load_predictions

    e = cfg.plan.export
    if not e.path:
        return None
    if not devkit_available():
        log.warning(
            "plan.export.path=%s: navsim's devkit is not importable here; in navsim's environment: "
            "python -m %s submission %s %s --version %s --team-name ... --authors ... --email ... "
            "--institution ... --country ...",
            e.path,
            ADAPTER,
            plans_file,
            e.path,
            e.version,
        )
        return None
    path = write_submission(
        load_predictions(plans_file),
        e.path,
        str(e.version),
        e.team_name,
        list(e.authors),
        e.email,
        e.institution,
        e.country,
    )
    log.info("navsim submission (%s keys): %s", e.version, path)
    return path


@register_stage(
    "plan",
    help="plans {token: (8, 3) poses} of plan.split with the trained planner, open-loop errors; no scoring",
    after=("planner",),
    applies=lambda cfg: OmegaConf.select(cfg, "planner.target") in TARGETS,
)
def run_plan(cfg: DictConfig, ctx: StageContext) -> dict[str, Any]:
    from walt.stages.reference import has_metric_cache

    split = str(cfg.plan.split)
    entry = build_plans(cfg, split)
    out = ctx.output_dir / "plans" / f"{split}.npz"
    out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(entry.file(PLANS), out)
    metrics = entry.metrics()
    ol = metrics["open_loop"]
    log.info(
        "plans for %d %s scenes: %s (open loop against the logged future: ADE %.3f m, FDE %.3f m)",
        metrics["scenes"],
        split,
        out,
        ol["ade"],
        ol["fde"],
    )
    submission = export_submission(cfg, out)
    if not has_metric_cache(cfg):
        log.info("closed-loop scores of real logs come from navsim's own scorer: %s", adapter_commands(out))
    return {
        "path": str(entry.path),
        "hash": entry.hash,
        "split": split,
        "scenes": int(metrics["scenes"]),
        "plans": str(out),
        "submission": str(submission) if submission else None,
        "open_loop": ol,
    }
