"""``walt-train``: the single entry point; ``stage=<name>`` picks what runs (default ``all``)."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from walt import __version__
from walt._conf import config_dir
from walt.stages import StageContext, StageStore, stage_plan
from walt.utils.io import atomic_write_json

log = logging.getLogger("walt")


def _single_log_output() -> None:
    """Lightning adds its own console handlers; under Hydra's logging they would print every line twice."""
    import lightning.pytorch  # noqa: F401  (import now, so its handlers exist before they are removed)

    for name in ("lightning.pytorch", "lightning.fabric"):
        logger = logging.getLogger(name)
        logger.handlers.clear()
        logger.propagate = True


def run(cfg: DictConfig) -> dict[str, Any]:
    """Run the stages ``cfg.stage`` names; returns ``{stage: result}`` and writes ``stages.json``."""
    _single_log_output()
    plan = stage_plan(cfg)
    output_dir = Path(HydraConfig.get().runtime.output_dir)
    ctx = StageContext(store=StageStore(cfg.paths.store), output_dir=output_dir)
    timings = {}
    for stage in plan:
        log.info("stage %s", stage.name)
        started = time.perf_counter()
        ctx.results[stage.name] = stage.run(cfg, ctx)
        timings[stage.name] = round(time.perf_counter() - started, 3)
    record = {"walt_version": __version__, "stages": ctx.results, "seconds": timings}
    atomic_write_json(output_dir / "stages.json", record)
    return ctx.results


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="train")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
