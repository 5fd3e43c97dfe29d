# @package _global_
# One training and one validation batch per training stage (Lightning's fast_dev_run): does the chain run?
defaults:
  - default
debug:
  name: fdr
  trainer:
    fast_dev_run: true
