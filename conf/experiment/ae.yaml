# @package _global_
# ae: the dual-branch autoencoder without alignment (L_rec alone), planner on its latents.
defaults:
  - override /tokenizer/objective: ae
experiment_name: ae
planner:
  target: latent
