# @package _global_
# walt: the dual-branch autoencoder aligned with the frozen world model (L_WALT), planner on its latents.
experiment_name: walt
tokenizer:
  objective: walt
  lambda_align: 0.1
planner:
  target: latent
