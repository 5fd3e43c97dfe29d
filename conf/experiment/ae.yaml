# @package _global_
# ae: the dual-branch autoencoder without alignment (lambda_align = 0), planner on its latents.
experiment_name: ae
tokenizer:
  objective: ae
  lambda_align: 0.0
planner:
  target: latent
