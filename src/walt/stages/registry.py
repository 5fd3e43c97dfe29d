"""The stage registry behind ``walt-train stage=<name>``.

A stage is a function ``run(cfg, ctx) -> dict`` registered under a name. ``stage=all`` runs the
chain: every registered stage whose ``applies(cfg)`` is true, in ``order``. Modules register
their stages on import (see ``walt.stages.__init__``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from walt.stages.store import StageStore


@dataclass
class StageContext:
    """What a stage gets besides the config: the store, the run folder, earlier results."""

    store: StageStore
    output_dir: Path
    results: dict[str, dict] = field(default_factory=dict)  # name -> what earlier stages of this run returned


StageFn = Callable[[DictConfig, StageContext], dict[str, Any]]


@dataclass(frozen=True)
class Stage:
    name: str
    run: StageFn
    help: str
    order: int
    applies: Callable[[DictConfig], bool]


STAGES: dict[str, Stage] = {}


def register_stage(
    name: str, *, help: str, order: int, applies: Callable[[DictConfig], bool] | None = None
) -> Callable[[StageFn], StageFn]:
    """Decorator: register ``fn`` as stage ``name`` at position ``order`` of the ``all`` chain."""

    def decorate(fn: StageFn) -> StageFn:
        if name in STAGES or name == "all":
            raise ValueError(f"stage name '{name}' is taken")
        STAGES[name] = Stage(name, fn, help, order, applies or (lambda cfg: True))
        return fn

    return decorate


def get_stage(name: str) -> Stage:
    if name not in STAGES:
        raise ValueError(f"unknown stage '{name}'; known stages: all, {', '.join(sorted(STAGES))}")
    return STAGES[name]


def stage_plan(cfg: DictConfig) -> list[Stage]:
    """The stages ``cfg.stage`` asks for, in the order they run."""
    if cfg.stage == "all":
        return [s for s in sorted(STAGES.values(), key=lambda s: s.order) if s.applies(cfg)]
    return [get_stage(str(cfg.stage))]


def stage_help() -> str:
    lines = [f"  {'all':<12} the chain for the chosen experiment (default)"]
    lines += [f"  {s.name:<12} {s.help}" for s in sorted(STAGES.values(), key=lambda s: s.order)]
    return "\n".join(lines)
