# @package _global_
# Seconds-long runs for tests and smoke checks. Each component adds its tiny preset here.
data:
  num_workers: 0
trainer:
  log_every_n_steps: 1
world:
  logs: {train: 12, val: 6, test: 6}
world_model:
  model: {width: 8, d_model: 32, layers: 1, heads: 2}
  train: {epochs: 2, batch_size: 16}
tokens:
  batch_size: 64
tokenizer:
  model: {hidden: 32, depth: 1, heads: 2}
  align: {hidden: 32}
  jepa: {slices: 64, predictor: {hidden: 32, depth: 1, heads: 2}}
  train: {epochs: 3, batch_size: 16}
planner:
  model: {hidden: 32, heads: 2, dual_blocks: 1, single_blocks: 1}
  repa: {hidden: 32}
  optim: {warmup_steps: 5}
  train: {epochs: 2, batch_size: 16, eval_batch_size: 64, val_every: 1}
eval:
  workers: 1          # the tiny test split is scored faster in-process than by spawning workers
plan:
  batch_size: 64
