# @package _global_
# A few batches of every epoch: the stages' own epochs, on a sliver of the data.
defaults:
  - default
debug:
  name: limit
  trainer:
    limit_train_batches: 3
    limit_val_batches: 2
