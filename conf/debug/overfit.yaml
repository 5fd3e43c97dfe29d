# @package _global_
# The same 3 training batches every epoch: a model that cannot drive its loss down on them has a bug.
defaults:
  - default
debug:
  name: overfit
  trainer:
    overfit_batches: 3
