# @package _global_
# Paper scale, for GPUs. Each component adds its paper preset here.
data:
  batch_size: 256
  num_workers: 8
  index_workers: 8
world:
  logs: {train: 12000, val: 1000, test: 2000}
