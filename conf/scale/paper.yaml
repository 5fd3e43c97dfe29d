# @package _global_
# Paper scale, for GPUs: only what differs from the component defaults. A section that exists only for
# one choice keeps its preset beside that choice (world/scale/, world_model/scale/, planner/objective/scale/).
defaults:
  - override /tokenizer/optim: paper   # the paper's constant 1e-4 for 100 epochs: its converged tokenizer
checkpoint_every_n_steps: 500   # epochs of minutes: a killed run loses at most 500 steps
data:
  num_workers: 8
  index_workers: 8
tokenizer:
  model: {hidden: 256, depth: 4, heads: 8}
  train: {epochs: 100, batch_size: 512}
planner:   # Epona's TrajDiT: 1 dual + 1 single block, hidden 1024, 8 heads; every world-model token
  model: {hidden: 1024, heads: 8, dual_blocks: 1, single_blocks: 1, cond_pool: null}
  optim: {lr: 1.0e-4, warmup_steps: 1000}
  train: {batch_size: 256}
