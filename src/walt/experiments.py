"""The study's vocabulary, named once: its experiments, their Stage 1 objectives and Stage 2 targets,
and the rule that ties REPA-Traj to them. Configs live in ``conf/experiment/<name>.yaml``."""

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
OBJECTIVES = ("ae", "walt", "jepa")  # Stage 1 objectives (tokenizer.objective); raw and blind have none
TARGETS = ("raw", "latent")  # what the Stage 2 planner generates (planner.target)
REC_LOSSES = ("paper", "normalized")  # readings of Stage 1's L_rec (tokenizer.rec_loss; walt.models.objectives)
PLAN_NOISE = ("scene", "log", "zero")  # a plan's starting noise (plan.noise; walt.models.flow)


def repa_problem(target: str | None, objective: str | None) -> str | None:
    """Why REPA-Traj (planner.repa.weight > 0) cannot run with this target and Stage 1 objective, or None."""
    if target == "raw" and objective == "jepa":
        return None
    return (
        "REPA-Traj (planner.repa.weight > 0) aligns a raw-target planner with the JEPA-Traj tokenizer; got "
        f"planner.target={target!r}, tokenizer.objective={objective!r} (use experiment=repa)"
    )


__all__ = ["BASELINE", "CONTROL", "EXPERIMENTS", "OBJECTIVES", "PLAN_NOISE", "REC_LOSSES", "TARGETS", "repa_problem"]
