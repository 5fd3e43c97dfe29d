"""LightningModules, one per training task; thin classes over the shared machinery of ``walt.tasks.base``
(each config names its class: ``tokenizer.task``, ``planner.task``)."""

from walt.tasks.planner import LatentPlanner, PlannerTask, REPATrajPlanner
from walt.tasks.tokenizer import JEPATrajPretraining, TokenizerPretraining, TokenizerTask
from walt.tasks.world_model import WorldModelPretraining

__all__ = [
    "JEPATrajPretraining",
    "LatentPlanner",
    "PlannerTask",
    "REPATrajPlanner",
    "TokenizerPretraining",
    "TokenizerTask",
    "WorldModelPretraining",
]
