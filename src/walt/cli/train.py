"""``walt-train``: the single entry point; ``stage=<name>`` picks what runs (default ``all``)."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from walt import __version__
from walt.cli.app import hydra_command
from walt.eval.score import TABLE_COLUMNS
from walt.stages import StageContext, StageStore, stage_plan
from walt.stages.preflight import check
from walt.utils.config import ConfigError
from walt.utils.io import atomic_write_json

log = logging.getLogger("walt")


def _single_log_output() -> None:
    """Lightning adds its own console handlers (to ``lightning``, ``lightning.pytorch``, ``lightning.fabric``);
    under Hydra's logging they would print every line twice."""
    import lightning.pytorch  # noqa: F401  (import now, so its handlers exist before they are removed)

    for name in ("lightning", "lightning.pytorch", "lightning.fabric"):
        logger = logging.getLogger(name)
        logger.handlers.clear()
        logger.propagate = True


BASIC_LAUNCHER = "hydra._internal.core_plugins.basic_launcher.BasicLauncher"


def _refuse_popen_ddp_in_multirun(cfg: DictConfig) -> None:
    """``strategy=ddp`` re-runs the command line once per rank, which Hydra's basic launcher (all jobs
    in this process) cannot; a submitit job's ranks are its tasks, started by SLURM (or torchrun)."""
    from hydra.types import RunMode

    hydra_cfg = HydraConfig.get()
    strategy = str(OmegaConf.select(cfg, "trainer.strategy", default=""))
    launcher = str(OmegaConf.select(hydra_cfg, "launcher._target_", default=BASIC_LAUNCHER))
    if hydra_cfg.mode == RunMode.MULTIRUN and strategy == "ddp" and launcher == BASIC_LAUNCHER:
        raise ConfigError(
            "trainer.strategy=ddp starts one process per GPU by re-running the command line, which Hydra's basic "
            "launcher cannot do in a multirun; use trainer=ddp_cpu / strategy=ddp_spawn for a local sweep, or a "
            "submitit launcher (hydra/launcher=submitit_slurm) whose jobs' tasks are the ranks"
        )


def _headline(cfg: DictConfig, results: dict, output_dir: Path) -> None:
    """Where everything is, and the scores, at the end of a run."""
    lines = [f"walt run finished: {output_dir}", f"  results      {output_dir / 'results.json'}"]
    if "planner" in results["stage_hashes"]:
        planner = StageStore(cfg.paths.store).existing("planner", results["stage_hashes"]["planner"])
        lines.append(f"  checkpoints  {planner.checkpoint.parent}")
    lines.append(f"  tensorboard  tensorboard --logdir {cfg.paths.log_dir}")
    if results.get("pdms") or results.get("epdms"):
        lines.append(f"  scores table {output_dir / 'eval' / 'table.md'}")
        parts = []
        if results.get("pdms"):
            p = results["pdms"]
            subs = ", ".join(f"{c.upper()} {100 * p[c]:.1f}" for c in TABLE_COLUMNS["v1"][:-1])
            parts.append(f"PDMS {100 * p['pdms']:.1f} ({subs})")
        if results.get("epdms"):
            parts.append(f"EPDMS {100 * results['epdms']['epdms']:.1f}")
        ev = results["eval"]
        lines.append(f"  {results['experiment'] or 'agent'}: {', '.join(parts)} on {ev['scenes']} {ev['split']} scenes")
        for name, b in results.get("baselines", {}).items():
            scores = [f"{k.upper()} {100 * b[k][k]:.1f}" for k in ("pdms", "epdms") if b.get(k)]
            lines.append(f"  {name}: {', '.join(scores)}")
    if "open_loop" in results and results["open_loop"].get("val"):
        v = results["open_loop"]["val"]
        lines.append(f"  val open loop: ADE {v['ade']:.3f} m, FDE {v['fde']:.3f} m")
    if "plans" in results:
        p = results["plans"]
        ol = p["open_loop"]
        lines.append(f"  plans        {p['plans']} ({p['scenes']} {p['split']} scenes)")
        lines.append(f"  {p['split']} open loop: ADE {ol['ade']:.3f} m, FDE {ol['fde']:.3f} m")
        if "eval" not in results and OmegaConf.select(cfg, "eval.metric_cache") is not None:
            lines.append(
                f"  closed loop  not scored by stage={cfg.stage}: stage=eval (or stage=all) scores these plans"
            )
        elif "eval" not in results:
            lines.append(
                "  closed loop  not scored here (real logs have no metric cache): PDMS / EPDMS come from navsim's "
                "own scorer replaying these plans (docs/evaluation.md)"
            )
    print("\n".join(lines), flush=True)


def _check_world_is_built(cfg: DictConfig, stages: list[str]) -> None:
    """A run of single stages (``stage=tokenizer``) reads the embedded world that ``stage=all`` builds first:
    where it is not built, say so before anything is written to the store."""
    from walt.stages.world import world_entry

    if "world" in stages or OmegaConf.select(cfg, "world.kind") != "embedded":
        return
    world = world_entry(cfg.paths.store, cfg.world)
    if not world.is_complete() and OmegaConf.select(cfg, "eval.predictions"):
        raise ConfigError(
            f"{cfg.eval.predictions}: plans are scored in the world they were planned in, and this command's "
            f"embedded world {world.hash} is not built in {cfg.paths.store}: give the world and scale overrides "
            "of the run that made them (e.g. scale=tiny)"
        )
    if not world.is_complete():
        raise ConfigError(
            f"stage={cfg.stage} reads the embedded world {world.hash} (of this command's world and scale "
            f"overrides), which is not built in {cfg.paths.store}: run the chain (stage=all), or stage=world and "
            "the stages before this one first; for a store or plans made with other overrides (e.g. scale=tiny), "
            "give those"
        )


def run(cfg: DictConfig) -> dict[str, Any]:
    """Run the stages ``cfg.stage`` names; returns ``{stage: result}``, writes ``stages.json`` and ``results.json``."""
    _refuse_popen_ddp_in_multirun(cfg)
    check(cfg)
    plan = stage_plan(cfg)
    _check_world_is_built(cfg, [s.name for s in plan])
    _single_log_output()  # after the checks: a command refused at start-up never imports Lightning
    output_dir = Path(HydraConfig.get().runtime.output_dir)
    ctx = StageContext(store=StageStore(cfg.paths.store), output_dir=output_dir)
    timings = {}
    for stage in plan:
        log.info("stage %s", stage.name)
        started = time.perf_counter()
        ctx.results[stage.name] = stage.run(cfg, ctx)
        timings[stage.name] = round(time.perf_counter() - started, 3)
    from walt.stages.store import secondary_rank

    if secondary_rank():  # a DDP rank other than 0 trained beside it; rank 0 writes the run's record
        return ctx.results
    record = {"walt_version": __version__, "stages": ctx.results, "seconds": timings}
    atomic_write_json(output_dir / "stages.json", record)
    if {"planner", "plan", "eval"} & set(ctx.results):
        from walt.stages.results import collect

        results = collect(cfg, ctx.results, timings)
        atomic_write_json(output_dir / "results.json", results)
        log.info("results: %s", output_dir / "results.json")
        _headline(cfg, results, output_dir)
        if metric := OmegaConf.select(cfg, "optimized_metric"):
            return optimized_value(results, str(metric))
    elif OmegaConf.select(cfg, "optimized_metric"):
        raise ConfigError(f"optimized_metric={cfg.optimized_metric}: stage={cfg.stage} writes no results.json")
    return ctx.results


def optimized_value(results: dict, metric: str) -> float:
    """The number ``metric`` (a dotted key) names in a run's ``results.json``, for a sweeper to optimise."""
    value: Any = results
    for part in metric.split("."):
        if not isinstance(value, dict) or part not in value:
            have = ", ".join(sorted(k for k, v in results.items() if isinstance(v, dict | float | int)))
            raise ConfigError(f"optimized_metric={metric}: results.json has no {part!r} there (its keys: {have})")
        value = value[part]
    if not isinstance(value, int | float) or isinstance(value, bool):
        raise ConfigError(f"optimized_metric={metric}: {value!r} is not a number")
    log.info("optimized_metric %s = %s", metric, value)
    return float(value)


main = hydra_command("train", "walt-train", run)


if __name__ == "__main__":
    main()
