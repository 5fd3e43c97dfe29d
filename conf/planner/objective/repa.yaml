# @package planner
# The rectified-flow loss plus REPA-Traj: the trajectory stream after the last dual-stream block aligned
# with z_sem of the frozen JEPA-Traj tokenizer (walt.models.repa). scale/repa_<scale>.yaml: what a preset changes.
defaults:
  - _self_
  - optional scale@_here_: repa_${scale}
objective: repa
task: walt.tasks.REPATrajPlanner
repa:
  weight: 0.1               # (paper)
  hidden: 512               # projector MLP width (2048 in REPA)
