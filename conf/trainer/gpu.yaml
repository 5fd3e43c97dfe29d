# One GPU. For bf16 autocast add trainer.precision=bf16-mixed.
defaults:
  - default
accelerator: gpu
devices: 1
