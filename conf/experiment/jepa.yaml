# @package _global_
# jepa: the dual-branch autoencoder trained with JEPA-Traj and SIGReg, planner on its latents.
experiment_name: jepa
tokenizer:
  objective: jepa
planner:
  target: latent
