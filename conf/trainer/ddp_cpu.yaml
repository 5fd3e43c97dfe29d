# Two CPU processes (gloo): DDP on a laptop, e.g. to check global-batch equivalence.
defaults:
  - default
accelerator: cpu
devices: 2
strategy: ddp_spawn
