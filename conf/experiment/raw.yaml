# @package _global_
# raw: the planner generates the 8 raw waypoints (8 tokens of x, y, yaw); no Stage 1.
experiment_name: raw
planner:
  target: raw
