# @package _global_
# jepa: the dual-branch autoencoder trained with JEPA-Traj and SIGReg, planner on its latents.
experiment_name: jepa
tokenizer:
  objective: jepa
  lambda_align: 0.0
planner:
  target: latent
