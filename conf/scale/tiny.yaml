# @package _global_
# Seconds-long runs for tests and smoke checks: only what differs from the component defaults. A section
# that exists only for one choice keeps its preset beside that choice (scale/tiny.yaml in world/,
# world_model/, tokenizer/objective/ and planner/objective/), so another choice never gets its keys.
trainer:
  log_every_n_steps: 1
tokens:
  batch_size: 64
tokenizer:
  model: {hidden: 32, depth: 1, heads: 2}
  train: {epochs: 3, batch_size: 16}
  ema_decay: null     # 0.99's horizon (about 100 steps) is longer than tiny's 14: the last step's weights
planner:
  model: {hidden: 32, heads: 2, dual_blocks: 1, single_blocks: 1}
  optim: {warmup_steps: 5}
  train: {epochs: 2, batch_size: 16, eval_batch_size: 64, val_every: 1}
eval:
  workers: 1          # the tiny test split is scored faster in-process than by spawning workers
plan:
  batch_size: 64
