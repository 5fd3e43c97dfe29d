"""Stage ``eval``: plans -> PDMS / EPDMS per scene, a summary and a table row (also ``walt-eval``)."""

from __future__ import annotations

import hashlib
import logging
import shutil
from importlib.metadata import version as package_version
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from walt.eval.predictions import load_predictions
from walt.eval.score import TABLE_COLUMNS
from walt.experiments import TARGETS
from walt.navsim_agent import PlansError
from walt.stages.plan import PLANS, build_plans
from walt.stages.reference import (
    SCORER_VERSION,
    build_references,
    has_metric_cache,
    load_references,
    split_metric_cache,
)
from walt.stages.registry import StageContext, register_stage
from walt.stages.store import SCENES, SUMMARY, StageEntry, StageStore
from walt.utils.io import atomic_write_json, atomic_write_text

log = logging.getLogger(__name__)
VERSIONS = {"v1": ("v1",), "v2": ("v2",), "both": ("v1", "v2")}


def versions(cfg: DictConfig) -> tuple[str, ...]:
    v = str(cfg.eval.version)
    if v not in VERSIONS:
        raise ValueError(f"eval.version={v!r}: expected v1, v2 or both")
    return VERSIONS[v]


def _eval_key(cfg: DictConfig) -> dict:
    return {
        "split": str(cfg.eval.split),
        "versions": list(versions(cfg)),
        "human_filter": bool(cfg.eval.human_filter),
        "scorer": SCORER_VERSION,  # a scorer change never reuses an old score
    }


def _agent(cfg: DictConfig) -> tuple[str, dict[str, np.ndarray] | str, dict]:
    """(name, plans, identity) of what is scored: a predictions file, or this experiment's planner."""
    if cfg.eval.predictions:
        path = Path(cfg.eval.predictions)
        digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
        return path.stem, load_predictions(path), {"predictions": digest}
    from walt.stages.checkpoint import checkpoint_sha256, given_checkpoint, plans_with_checkpoint
    from walt.stages.plan import PLANS, build_plans, plan_entry
    from walt.stages.planner import planner_entry

    if plans_with_checkpoint(cfg):  # ckpt_path: a planner checkpoint's plans of eval.split
        path = given_checkpoint(cfg)
        planned = build_plans(cfg, str(cfg.eval.split))
        identity = {"planner_checkpoint": checkpoint_sha256(path), "plan": planned.hash}
        name = OmegaConf.select(cfg, "experiment_name") or "planner"
        return f"{name}_{path.stem}", load_predictions(planned.file(PLANS)), identity
    entry = planner_entry(cfg.paths.store, cfg)
    identity = {"planner": entry.hash, "plan": plan_entry(cfg, str(cfg.eval.split)).hash}  # plan.noise included
    return OmegaConf.select(cfg, "experiment_name") or "planner", entry, identity


def _summary(rows: list[dict], vs, extra: dict) -> dict:
    from walt.eval.score import summarize

    return summarize(rows, vs) | extra


def _table_row(name: str, summary: dict, vs) -> str:
    cells = [name]
    for v, cols in TABLE_COLUMNS.items():
        if v in vs:
            cells += [f"{100 * summary[f'{v}_{c}']:.1f}" for c in cols]
    return "| " + " | ".join(cells) + " |"


def table_header(vs) -> str:
    cols = ["agent"] + [c.upper() for v, names in TABLE_COLUMNS.items() if v in vs for c in names]
    return "| " + " | ".join(cols) + " |\n|" + "---|" * len(cols)


def _stamp(cfg: DictConfig, tokens, identity: dict) -> dict:
    from walt.eval.score import SEMANTICS
    from walt.eval.split import token_list_hash
    from walt.stages.reference import reference_entry

    return {
        "semantics": dict(SEMANTICS),
        "scorer": SCORER_VERSION,
        "split": str(cfg.eval.split),
        "token_list_hash": token_list_hash(tokens),
        "human_filter": bool(cfg.eval.human_filter),
        "stage_hashes": identity | {"reference": reference_entry(cfg).hash},
        "packages": {p: package_version(p) for p in ("walt", "numpy", "scipy", "shapely", "torch")},
    }


def score_agent(cfg: DictConfig, name: str, agent, identity: dict) -> StageEntry:
    """Score ``agent`` (plans, a planner entry or a baseline name) into its own eval store entry."""
    from walt.eval.split import available_workers, metric_cache_paths, score_split, write_rows_csv

    entry = StageStore(cfg.paths.store).entry("eval", _eval_key(cfg) | {"agent": name}, identity)
    if entry.is_complete():
        return entry
    paths = metric_cache_paths(split_metric_cache(cfg))
    refs = load_references(cfg)
    vs = versions(cfg)
    plans, stamped = agent, dict(identity)
    if isinstance(agent, StageEntry):  # this experiment's planner: the plans of stage plan
        planned = build_plans(cfg, str(cfg.eval.split))
        plans, stamped["plan"] = load_predictions(planned.file(PLANS)), planned.hash

    def make(work: Path) -> None:
        extra = 0
        if isinstance(plans, dict):
            unknown = sorted(set(plans) - set(paths))
            extra = len(unknown)
            if unknown:
                log.warning(
                    "%s: %d plan(s) for scenes that are not in split %s (e.g. %s) are not scored",
                    name,
                    extra,
                    cfg.eval.split,
                    ", ".join(unknown[:3]),
                )
            missing = sorted(set(paths) - set(plans))
            if missing:
                raise PlansError(
                    f"{name}: {len(missing)} scene(s) of split {cfg.eval.split} have no plan, e.g. {missing[:3]}; "
                    + _where_plans_belong(cfg, set(plans))
                )
        rows = score_split(
            paths,
            plans,
            refs,
            vs,
            bool(cfg.eval.human_filter),
            available_workers(cfg.eval.workers),
            bool(cfg.eval.progress),
        )
        write_rows_csv(work / SCENES, rows)
        summary = _summary(rows, vs, {"agent": name, "predictions_not_scored": extra} | _stamp(cfg, paths, stamped))
        atomic_write_json(work / SUMMARY, summary)
        atomic_write_text(work / "row.md", table_header(vs) + "\n" + _table_row(name, summary, vs) + "\n")

    return entry.ensure(make)


def _where_plans_belong(cfg: DictConfig, tokens: set[str]) -> str:
    """What to do about plans that miss scenes of the scored split: the split that holds them, if any."""
    from walt.stages.reference import metric_cache_splits

    holding = {split: len(tokens & scenes) for split, scenes in metric_cache_splits(cfg).items()}
    best = max(holding, key=holding.get, default=None)
    if best is not None and best != str(cfg.eval.split) and holding[best] == len(tokens):
        return f"all {len(tokens)} plans are of split {best}: score them with eval.split={best}"
    if best is None or holding[best] == 0:
        return (
            f"none of the {len(tokens)} plans is a scene of this world's splits: were they planned with other "
            "world or scale overrides (e.g. scale=tiny)? Give those"
        )
    return f"plan every scene of split {cfg.eval.split} (walt-train stage=plan plan.split={cfg.eval.split})"


def _to_tensorboard(logdir: Path, result: dict, table: str, step: int) -> None:
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(str(logdir)) as writer:
        for agent, scores in result.items():
            for key, value in scores.items():
                if key.startswith(("v1_", "v2_")) and isinstance(value, float) and value == value:
                    writer.add_scalar(f"{agent}/{key}", value, step)
        writer.add_text("pdm_scores", table, step)


@register_stage(
    "eval",
    help="score plans with NAVSIM's PDMS (v1.1) and EPDMS (v2.2): per-scene CSV, summary, table row",
    after=("plan", "reference"),
    applies=lambda cfg: (
        has_metric_cache(cfg)
        and (bool(OmegaConf.select(cfg, "eval.predictions")) or OmegaConf.select(cfg, "planner.target") in TARGETS)
    ),
)
def run_eval(cfg: DictConfig, ctx: StageContext) -> dict[str, Any]:
    build_references(cfg)
    vs = versions(cfg)
    name, agent, identity = _agent(cfg)
    entries = {name: score_agent(cfg, name, agent, identity)}
    from walt.stages.world import world_entry

    base_identity = {"world": world_entry(cfg.paths.store, cfg.world).hash} if cfg.world.kind == "embedded" else {}
    for baseline in cfg.eval.baselines or []:
        entries[baseline] = score_agent(cfg, baseline, str(baseline), base_identity)
    out_dir = ctx.output_dir / "eval"
    out_dir.mkdir(parents=True, exist_ok=True)
    lines, result = [table_header(vs)], {}
    for n, entry in entries.items():
        summary = entry.summary()
        lines.append(_table_row(n, summary, vs))
        shutil.copyfile(entry.scenes, out_dir / f"{n}_scenes.csv")
        shutil.copyfile(entry.file(SUMMARY), out_dir / f"{n}_summary.json")
        scores = {k: summary[k] for k in summary if k.startswith(("v1_", "v2_"))}
        result[n] = scores | {"path": str(entry.path), "hash": entry.hash}
    table = "\n".join(lines) + "\n"
    atomic_write_text(out_dir / "table.md", table)
    _to_tensorboard(ctx.output_dir / "tb" / f"eval_{name}", result, table, int(cfg.seed))
    log.info("PDM scores on %s (%%):\n%s", cfg.eval.split, table)
    return result
