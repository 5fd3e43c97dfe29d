# @package _global_
# jepa: the dual-branch autoencoder trained with JEPA-Traj and SIGReg, planner on its latents.
defaults:
  - override /tokenizer/objective: jepa
experiment_name: jepa
planner:
  target: latent
