"""The study's vocabulary, named once: its experiments, their Stage 1 objectives and Stage 2 targets.
Configs live in ``conf/experiment/<name>.yaml``."""

from __future__ import annotations

EXPERIMENTS = (
    "raw",
    "ae",
    "jepa",
    "repa",
    "walt",
    "blind",
)  # the paper's variants and the blind control, in table order
BASELINE = "raw"  # what every paired difference is taken against
CONTROL = "blind"  # raw conditioned on another scene's tokens
OBJECTIVES = (
    "ae",
    "walt",
    "jepa",
)  # the study's Stage 1 objectives (conf/tokenizer/objective/); raw and blind have none
TARGETS = ("raw", "latent")  # what the Stage 2 planner generates (planner.target)
PLAN_NOISE = ("scene", "log", "zero")  # a plan's starting noise (plan.noise; walt.models.flow)


__all__ = ["BASELINE", "CONTROL", "EXPERIMENTS", "OBJECTIVES", "PLAN_NOISE", "TARGETS"]
