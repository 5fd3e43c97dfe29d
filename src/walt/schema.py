"""The typed schema of walt's configuration: one dataclass per config section, checked once at start-up.

Each dataclass's annotations say what a key may hold, its field metadata its bounds (``walt.utils.fields``),
its ``__post_init__`` the rules that tie its fields together; ``walt.validate`` checks a plain mapping
against them (and re-exported here, so ``walt.schema`` is the one import); ``walt.stages.preflight``
checks a composed config against :data:`ROOTS` and adds the rules that span sections.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

from walt.data.splits import SPLITS
from walt.experiments import PLAN_NOISE, TARGETS
from walt.models.objectives import REC_LOSSES
from walt.models.optim import OptimConfig
from walt.models.repa import REPAConfig
from walt.utils.fields import class_path, count, matching, nonneg, positive
from walt.validate import (
    UNRESOLVED,
    Filled,
    Plugin,
    config_class,
    hints,
    load_class,
    plugin_problems,
    problems,
    resolved,
    unknown_problems,
    value_problems,
)

# ------------------------------------------------------------------------------------------ walt's sections


NAME, NAMED = r"[A-Za-z][\w.-]*", "a name (letters, digits, _ . -, from a letter)"  # it names folders and runs


@dataclass(frozen=True, kw_only=True)
class Paths:
    root: str
    store: str
    log_dir: str
    output_dir: str
    openscene: str


@dataclass(frozen=True, kw_only=True)
class EmbeddedWorld:
    """``conf/world/embedded.yaml``; the rest of its rules are ``WorldConfig``'s (``None``: its default)."""

    kind: Literal["embedded"]
    seed: int = nonneg(0)
    logs: dict[str, Any] | None = None
    scenes_per_log: dict[str, Any] | None = None
    templates: dict[str, Any] | None = None
    workers: int | None = nonneg(None)
    progress: bool | None = None
    preview: int | None = nonneg(None)

    def __post_init__(self) -> None:
        from walt.data.synth.config import WorldConfig

        WorldConfig.from_dict({k: v for k, v in dataclasses.asdict(self).items() if v is not None})


@dataclass(frozen=True, kw_only=True)
class NavsimWorld:
    """``conf/world/navsim.yaml``: real logs, nothing generated."""

    kind: Literal["navsim"]
    seed: int = nonneg(0)


@dataclass(frozen=True, kw_only=True)
class BevGrid:
    """``world_model.grid``: ``walt.world_model.bev.Grid``'s fields, with their bounds."""

    size: int = count(64)
    resolution: float = positive(1.0)
    x_min: float = -16.0


@dataclass(frozen=True, kw_only=True)
class StageTrain:
    epochs: int = count(1)
    batch_size: int = count(1)


@dataclass(frozen=True, kw_only=True)
class EmbeddedWorldModel:
    """``conf/world_model/embedded.yaml``."""

    kind: Literal["embedded"]
    name: str
    seed: int = nonneg(0)
    grid: BevGrid = field(default_factory=BevGrid)
    model: Plugin
    pos_weight: float = positive(5.0)
    optim: OptimConfig
    compile: bool = False
    train: StageTrain
    workers: int = nonneg(2)
    num_workers: int = nonneg(0)
    progress: bool = True
    # ours, a control (conf/world_model/privileged.yaml): the dynamic layers whose ground-truth future
    # the encoder also sees (walt.world_model.bev.PRIVILEGED; never the ego's); absent: none
    privileged: list[Literal["vehicles", "red_lights"]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if len(set(self.privileged)) != len(self.privileged):
            raise ValueError(f"privileged={list(self.privileged)}: each layer once")


@dataclass(frozen=True, kw_only=True)
class ExternalWorldModel:
    """``conf/world_model/external.yaml``: your own world model's token store."""

    kind: Literal["external"]
    name: str
    seed: int = nonneg(0)
    store: str
    config_hash: str | None = None
    encoder: str | None = matching(None, r"[A-Za-z_][\w.]*:[A-Za-z_][\w.]*", "package.module:function")
    encoder_args: dict[str, Any] | None = None
    grid: tuple[int, int] | None = None
    progress: bool = True


@dataclass(frozen=True, kw_only=True)
class Tokens:
    """``conf/tokens/default.yaml``."""

    dtype: Literal["float16", "float32"] = "float16"
    pool: str | None = matching(None, r"mean|avg[1-9]\d*x[1-9]\d*", "null, mean or avg<h>x<w>")
    shard_rows: int | None = count(None)
    batch_size: int = count(256)
    rebuild: bool = False


@dataclass(frozen=True, kw_only=True)
class TokenizerTrain:
    epochs: int = count(30)
    batch_size: int = count(128)
    group_size: int = count(4)


@dataclass(frozen=True, kw_only=True)
class TokenizerSection:
    """``conf/tokenizer/``: Stage 1; ``terms`` are the objective's loss-term plug-ins (``walt.models.terms``)."""

    objective: str | None = matching(None, NAME, NAMED)  # the objective's name, set by its file
    task: str | None = class_path(None)
    terms: dict[str, Plugin] = field(default_factory=dict)
    model: Plugin
    lambda_rec: float = nonneg(1.0)
    rec_loss: Literal[REC_LOSSES] = "paper"
    lambda_kinematics: float = nonneg(0.0)
    optim: OptimConfig
    ema_decay: float | None = None  # ours: the exported tokenizer is an EMA of the weights
    compile: bool = False
    train: TokenizerTrain = field(default_factory=TokenizerTrain)

    def __post_init__(self) -> None:
        if self.ema_decay is not None and not 0.0 < self.ema_decay < 1.0:
            raise ValueError(f"ema_decay={self.ema_decay}: the moving average's decay per step, in (0, 1)")


@dataclass(frozen=True, kw_only=True)
class Flow:
    steps: int = count(10)
    sample_seed: int = nonneg(0)


@dataclass(frozen=True, kw_only=True)
class PlannerTrain:
    epochs: int = count(20)
    batch_size: int = count(64)
    eval_batch_size: int = count(256)
    val_every: int = count(5)


@dataclass(frozen=True, kw_only=True)
class PlannerSection:
    """``conf/planner/``: Stage 2; ``repa`` only with the repa objective."""

    target: Literal[TARGETS] | None = None
    objective: str | None = matching(None, NAME, NAMED)
    task: str | None = class_path(None)
    model: Plugin
    flow: Flow = field(default_factory=Flow)
    repa: REPAConfig | None = None
    optim: OptimConfig
    compile: bool = False
    train: PlannerTrain = field(default_factory=PlannerTrain)


@dataclass(frozen=True, kw_only=True)
class Export:
    path: str | None = None
    version: Literal["v1", "v2"] = "v2"
    team_name: str = ""
    authors: list[str] = field(default_factory=list)
    email: str = ""
    institution: str = ""
    country: str = ""


@dataclass(frozen=True, kw_only=True)
class Plan:
    """``conf/plan/default.yaml``."""

    split: str
    batch_size: int = count(256)
    noise: Literal[PLAN_NOISE] = "scene"
    progress: bool = True
    export: Export = field(default_factory=Export)


@dataclass(frozen=True, kw_only=True)
class Eval:
    """``conf/eval/default.yaml``."""

    split: str = "test"
    metric_cache: str | None = None
    maps: str | None = None
    version: Literal["v1", "v2", "both"] = "both"
    human_filter: bool = True
    baselines: list[str] | None = None
    predictions: str | None = None
    workers: int = nonneg(2)
    progress: bool = True


@dataclass(frozen=True, kw_only=True)
class Split:
    """One of ``data.splits`` (``walt.data.splits.SplitSpec``)."""

    logs_dir: str
    logs: list[str] | str | None = None
    tokens: list[str] | str | None = None
    frame_interval: int | None = count(1)
    num_future_frames: int | None = count(None, least=8)  # the 8 planned poses at least


@dataclass(frozen=True, kw_only=True)
class Data:
    """``conf/data/``: ``walt.data.WaltDataModule``'s arguments (the stage adds batch_size and group_size)."""

    _target_: str = class_path("walt.data.WaltDataModule")
    splits: dict[Literal[SPLITS], Split | None]
    index_dir: str | None = None
    token_store: str | None = None
    token_store_hash: str | None = None
    shuffle_tokens: bool = False
    eval_batch_size: int | None = count(None)
    num_workers: int = nonneg(0)
    num_history_frames: int = count(4)
    num_future_frames: int = count(10, least=8)
    has_route: bool = True
    strict: bool = False
    skip_bad: bool = False
    skip_irregular: bool = False
    spacing_tolerance_s: float = nonneg(0.1)
    index_workers: int = nonneg(0)
    seed: int = nonneg(0)
    progress: bool = True


TRAINING_KEYS = (
    "fast_dev_run",
    "limit_train_batches",
    "limit_val_batches",
    "limit_test_batches",
    "limit_predict_batches",
    "max_steps",
    "min_steps",
    "max_epochs",
    "min_epochs",
    "max_time",
    "overfit_batches",
    "accumulate_grad_batches",
    "gradient_clip_val",
    "val_check_interval",
    "check_val_every_n_epoch",
)
NOT_IN_KEY = (
    "it changes what a stage trains but is not part of the stage's key (epochs are <stage>.train.epochs; "
    "trial runs of one batch or a few batches: debug=fdr|limit|overfit, whose entries are keyed apart)"
)


@dataclass(frozen=True, kw_only=True)
class Trainer:
    """``conf/trainer/``: the ``lightning.pytorch.Trainer`` arguments a stage does not set itself and that
    do not change what it trains (the stage-store key is made of the rest)."""

    refused = dict.fromkeys(TRAINING_KEYS, NOT_IN_KEY)

    _target_: str = class_path("lightning.pytorch.Trainer")
    accelerator: str = "auto"
    devices: int | str | list[int] = "auto"
    num_nodes: int = count(1)
    strategy: str = "auto"
    precision: str | int = "32-true"
    log_every_n_steps: int = count(50)
    deterministic: bool | str = False
    enable_progress_bar: bool = True
    sync_batchnorm: bool = False


@dataclass(frozen=True, kw_only=True)
class Debug:
    """``conf/debug/``: a debug preset, its trainer settings keyed by every training stage."""

    name: str
    trainer: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class TrainRoot:
    """``conf/train.yaml`` (walt-train, walt-cache). ``hydra``, ``logger`` and ``callbacks`` are Hydra's and
    Lightning's own (any ``_target_`` of the user's), not checked here."""

    stage: str
    experiment_name: str | None = None
    seed: int = count(0, least=0)
    checkpoint_every_n_steps: int = nonneg(0)
    ckpt_path: str | None = None
    optimized_metric: str | None = None
    debug: Debug | None = None
    paths: Paths
    world: EmbeddedWorld | NavsimWorld
    world_model: EmbeddedWorldModel | ExternalWorldModel
    tokens: Tokens = field(default_factory=Tokens)
    tokenizer: TokenizerSection
    planner: PlannerSection
    plan: Plan
    eval: Eval = field(default_factory=Eval)
    data: Data
    trainer: Trainer = field(default_factory=Trainer)
    callbacks: Any = None
    logger: Any = None
    hydra: Any = None


@dataclass(frozen=True, kw_only=True)
class SynthRoot(TrainRoot):
    """``conf/synth.yaml`` (walt-synth)."""

    preview: int = nonneg(0)


@dataclass(frozen=True, kw_only=True)
class EvalRoot(TrainRoot):
    """``conf/evaluate.yaml`` (walt-eval)."""

    version: Literal["v1", "v2", "both"] = "both"
    predictions: str | None = None


ROOTS = {"train": TrainRoot, "cache": TrainRoot, "synth": SynthRoot, "evaluate": EvalRoot}  # by config name
UNCHECKED = ("hydra", "logger", "callbacks")  # root keys left as they are (not resolved, not checked)


def root_schema(app: str | None) -> type:
    """The root schema of the app whose primary config is ``app`` (``train`` for any other)."""
    return ROOTS.get(app or "train", TrainRoot)


__all__ = [
    "ROOTS",
    "UNCHECKED",
    "UNRESOLVED",
    "Filled",
    "Plugin",
    "class_path",
    "config_class",
    "count",
    "hints",
    "load_class",
    "matching",
    "nonneg",
    "plugin_problems",
    "positive",
    "problems",
    "resolved",
    "root_schema",
    "unknown_problems",
    "value_problems",
]
