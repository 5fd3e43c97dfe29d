"""Stages of the pipeline, their registry and the stage store.

Importing this package registers every stage; each stage lives in its own module.
"""

# registered in pipeline order (the order ``stage=all`` breaks ties by)
from walt.stages import world  # noqa: I001,F401
from walt.stages import data, world_model, tokens, tokenizer, planner, plan, reference, evaluate  # noqa: F401
from walt.stages.registry import STAGES, Stage, StageContext, get_stage, register_stage, stage_help, stage_plan
from walt.stages.store import StageEntry, StageStore

__all__ = [
    "STAGES",
    "Stage",
    "StageContext",
    "StageEntry",
    "StageStore",
    "get_stage",
    "register_stage",
    "stage_help",
    "stage_plan",
]
