# @package _global_
# The embedded default: minutes on 2 CPU cores. Each component adds its default preset here.
data:
  num_workers: 0   # the index serves batches faster in-process than worker processes on 2 cores
world:
  logs: {train: 2000, val: 200, test: 400}
world_model:
  model: {width: 16, d_model: 128, layers: 2, heads: 4}
  train: {epochs: 4, batch_size: 64}
tokenizer:
  model: {hidden: 128, depth: 2, heads: 4}
  train: {epochs: 30, batch_size: 128}
planner:
  model: {hidden: 128, heads: 4, dual_blocks: 2, single_blocks: 2, cond_pool: [4, 4]}
  train: {epochs: 20, batch_size: 64}
eval:
  workers: 2
plan:
  batch_size: 256
