# @package _global_
# ae: the dual-branch autoencoder without alignment (no L_WALT term), planner on its latents.
experiment_name: ae
tokenizer:
  objective: ae
planner:
  target: latent
