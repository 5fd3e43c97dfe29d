# @package _global_
# Lightning's simple profiler: the time of every hook and step, printed when each training stage ends.
defaults:
  - default
debug:
  name: profiler
  trainer:
    profiler: simple
