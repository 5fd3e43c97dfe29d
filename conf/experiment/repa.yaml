# @package _global_
# repa: the raw planner plus REPA-Traj, aligning its trajectory stream (after the last dual-stream
# block) with z_sem of the frozen JEPA-Traj tokenizer (the jepa experiment's, same seed), weight 0.1.
experiment_name: repa
tokenizer:
  objective: jepa
planner:
  target: raw
  repa:
    weight: 0.1
