# DDP over GPUs and nodes: every visible GPU of each node (devices=-1). Launch with torchrun or
# under SLURM (srun); Lightning picks the environment up. For Hydra multirun use ddp_spawn or the
# submitit launcher instead of this popen strategy.
defaults:
  - default
accelerator: gpu
devices: -1
num_nodes: 1
strategy: ddp
sync_batchnorm: false
