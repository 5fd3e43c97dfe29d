"""What each configuration value may be: the tables ``walt.stages.preflight`` checks before any stage.

A key is checked when the composed config has it; a ``null`` value is left to the code that reads it.
"""

from __future__ import annotations

from walt.experiments import OBJECTIVES, PLAN_NOISE, REC_LOSSES

# counts that must be integers >= the minimum (when the config has them)
COUNTS = {
    **{
        f"{stage}.train.{key}": 1
        for stage in ("world_model", "tokenizer", "planner")
        for key in ("epochs", "batch_size")
    },
    "planner.train.eval_batch_size": 1,
    "planner.train.val_every": 1,
    "planner.flow.steps": 1,
    **{f"{stage}.optim.warmup_steps": 0 for stage in ("world_model", "tokenizer", "planner")},
    "tokens.batch_size": 1,
    "plan.batch_size": 1,
    "eval.workers": 0,
    "world.workers": 0,
    "world_model.workers": 0,
    "world_model.num_workers": 0,
    "data.num_workers": 0,
    "data.index_workers": 0,
    "seed": 0,
    "checkpoint_every_n_steps": 0,
    "tokens.shard_rows": 1,
    "tokenizer.align.hidden": 1,
    "tokenizer.train.group_size": 1,
    "tokenizer.jepa.sigreg_reference_batch": 1,
    "tokenizer.jepa.slices": 1,
    "tokenizer.jepa.knots": 3,
    **{f"tokenizer.jepa.predictor.{key}": 1 for key in ("hidden", "depth", "heads")},
    "planner.repa.hidden": 1,
    "planner.flow.sample_seed": 0,
    "data.seed": 0,
    "data.eval_batch_size": 1,
    "data.num_history_frames": 1,
    "data.num_future_frames": 8,
    "world.seed": 0,
    "world_model.seed": 0,
    "world_model.grid.size": 1,
}
# numbers that must be >= the minimum (> it where the minimum is given as ``(m, "exclusive")``)
NUMBERS = {
    "tokenizer.lambda_rec": 0.0,
    "tokenizer.lambda_align": 0.0,
    "tokenizer.lambda_kinematics": 0.0,
    "tokenizer.align.scale_reach": (0.0, "exclusive"),  # and <= 1 (checked with the other relations)
    "tokenizer.jepa.lambda_pred": 0.0,
    "tokenizer.jepa.lambda_sigreg": 0.0,
    "planner.repa.weight": 0.0,
    **{f"{stage}.optim.weight_decay": 0.0 for stage in ("world_model", "tokenizer", "planner")},
    **{f"{stage}.optim.floor": 0.0 for stage in ("world_model", "tokenizer", "planner")},
    **{f"{stage}.optim.lr": (0.0, "exclusive") for stage in ("world_model", "tokenizer", "planner")},
    "world_model.pos_weight": (0.0, "exclusive"),
    "world_model.grid.resolution": (0.0, "exclusive"),
    "tokenizer.align.init_temperature": (0.0, "exclusive"),
    "tokenizer.align.max_scale": 1.0,
    "tokenizer.jepa.t_max": (0.0, "exclusive"),
    "data.spacing_tolerance_s": 0.0,
}
CHOICES = {
    "world.kind": ("embedded", "navsim"),
    "world_model.kind": ("embedded", "external"),
    "tokenizer.objective": OBJECTIVES,
    "tokenizer.rec_loss": REC_LOSSES,
    "plan.noise": PLAN_NOISE,
    "tokenizer.model.num_poses": (8,),  # the data's trajectories: 8 poses at 2 Hz
    "planner.model.ego_channels": (0, 8),  # none, or the data's 8 ego-status channels
    "plan.export.version": ("v1", "v2"),
    "tokens.dtype": ("float16", "float32"),
    **{f"{stage}.optim.schedule": ("constant", "cosine") for stage in ("world_model", "tokenizer", "planner")},
}
FLAGS = (
    "tokens.rebuild",
    *(f"data.{key}" for key in ("shuffle_tokens", "has_route", "strict", "skip_bad", "skip_irregular", "progress")),
    *(f"{section}.progress" for section in ("world", "world_model", "plan", "eval")),
    "eval.human_filter",
    "tokenizer.align.centre_teacher",
    *(
        f"{stage}.{key}"
        for stage in ("world_model", "tokenizer", "planner")
        for key in ("compile", "optim.decay_vectors")
    ),
)
BASELINES = ("human", "constant_velocity")
ZERO_ALLOWED = {"ego_channels", "dual_blocks", "single_blocks"}  # model fields for which 0 means "none"
