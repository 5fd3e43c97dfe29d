# @package _global_
# walt: the dual-branch autoencoder aligned with the frozen world model (L_WALT), planner on its latents.
defaults:
  - override /tokenizer/objective: walt
experiment_name: walt
planner:
  target: latent
