"""The stage registry behind ``walt-train stage=<name>``.

A stage is a function ``run(cfg, ctx) -> dict`` registered under a name with the stages whose
outputs it reads (``after``). ``stage=all`` runs the chain: every registered stage whose
``applies(cfg)`` is true, in an order where each stage comes after what it reads (among the
stages ready at a step, the one registered first). Modules register their stages on import, in
``walt.stages.__init__``; the graph of the shipped stages:

    world ─> data ─> world_model ─> tokens ─> tokenizer ─> planner ─> plan ─> eval
                 └──────────────────────────────────────────> reference ──┘
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from walt.stages.keys import Reads
from walt.stages.store import StageStore
from walt.utils.config import ConfigError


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
    after: tuple[str, ...]
    applies: Callable[[DictConfig], bool]
    reads: Callable[[DictConfig], Reads] | None = None  # the config its key is made of (walt.stages.keys)


STAGES: dict[str, Stage] = {}


def register_stage(
    name: str,
    *,
    help: str,
    after: tuple[str, ...] = (),
    applies: Callable[[DictConfig], bool] | None = None,
    reads: Callable[[DictConfig], Reads] | None = None,
) -> Callable[[StageFn], StageFn]:
    """Decorator: register ``fn`` as stage ``name``, run after the stages named in ``after``; ``reads(cfg)``
    names the config sections its key is made of (``walt.stages.keys``), where it keys on sections."""

    def decorate(fn: StageFn) -> StageFn:
        if name in STAGES or name == "all":
            raise ValueError(f"stage name '{name}' is taken")
        unknown = [a for a in after if a not in STAGES]
        if unknown:
            raise ValueError(f"stage '{name}' comes after unregistered stage(s) {unknown}: register those first")
        STAGES[name] = Stage(name, fn, help, tuple(after), applies or (lambda cfg: True), reads)
        return fn

    return decorate


def get_stage(name: str) -> Stage:
    if name not in STAGES:
        raise ConfigError(f"unknown stage '{name}'; known stages: all, {', '.join(chain())}")
    return STAGES[name]


def chain() -> list[str]:
    """Every registered stage, each after the stages it reads; ties go to the one registered first."""
    done: list[str] = []
    pending = list(STAGES)  # registration order
    while pending:
        ready = next(n for n in pending if all(a in done for a in STAGES[n].after))  # `after` is registered first
        done.append(ready)
        pending.remove(ready)
    return done


def stage_plan(cfg: DictConfig) -> list[Stage]:
    """The stages ``cfg.stage`` asks for, in the order they run."""
    if cfg.stage == "all":
        return [STAGES[n] for n in chain() if STAGES[n].applies(cfg)]
    return [get_stage(str(cfg.stage))]


def stage_help() -> str:
    lines = [f"  {'all':<12} the chain for the chosen experiment (default)"]
    for n in chain():
        s = STAGES[n]
        needs = f" (after {', '.join(s.after)})" if s.after else ""
        lines.append(f"  {n:<12} {s.help}{needs}")
    return "\n".join(lines)
