"""Stages of the pipeline, their registry and the stage store.

Importing this package registers every stage; each stage lives in its own module.
"""

from walt.stages import data, evaluate, planner, reference, tokenizer, tokens, world, world_model  # noqa: F401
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
