# @package _global_
# Paper scale, for GPUs. Each component adds its paper preset here.
checkpoint_every_n_steps: 500   # epochs of minutes: a killed run loses at most 500 steps
data:
  num_workers: 8
  index_workers: 8
world:
  logs: {train: 12000, val: 1000, test: 2000}
world_model:
  grid: {size: 128, resolution: 0.5, x_min: -16.0}
  model: {grid: 8, width: 64, d_model: 256, layers: 4, heads: 8}
  train: {epochs: 30, batch_size: 256}
tokenizer:
  model: {hidden: 256, depth: 4, heads: 8}
  jepa: {predictor: {hidden: 256, depth: 4, heads: 8}}
  train: {epochs: 100, batch_size: 512}
planner:   # Epona's TrajDiT: 1 dual + 1 single block, hidden 1024, 8 heads; every world-model token
  model: {hidden: 1024, heads: 8, dual_blocks: 1, single_blocks: 1, cond_pool: null}
  repa: {hidden: 2048}
  optim: {lr: 1.0e-4, warmup_steps: 1000}
  train: {epochs: 20, batch_size: 256}
eval:
  workers: 2
plan:
  batch_size: 256
