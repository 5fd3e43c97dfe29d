# @package _global_
# repa: the raw planner plus REPA-Traj, aligning its trajectory stream (after the last dual-stream
# block) with z_sem of the frozen JEPA-Traj tokenizer (the jepa experiment's, same seed), weight 0.1.
defaults:
  - override /tokenizer/objective: jepa
  - override /planner/objective: repa
experiment_name: repa
planner:
  target: raw
