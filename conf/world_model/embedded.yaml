# The embedded world model (walt.world_model): a BEV-history encoder to an 8 x 8 grid of d_w = 128
# tokens, pretrained to predict the next 2 s of BEV on the train split (val selects), then frozen.
# scale/<scale>.yaml: what a scale preset changes.
defaults:
  - _self_
  - optional scale@_here_: ${scale}
kind: embedded
name: walt-bev-world-model
seed: 0                     # world_model.seed: one frozen teacher for every variant and seed of a grid
grid: {size: 64, resolution: 1.0, x_min: -16.0}   # 64 x 64 px of 1 m, 16 m behind to 48 m ahead of the rear axle
model:                      # walt.world_model.model.WorldModelConfig's fields; in_channels, out_channels and
  _target_: walt.world_model.model.BevWorldModel  # raster come from the rasteriser and `grid`
  grid: 8                   # tokens per side: M = 64
  width: 16
  d_model: 128              # d_w
  layers: 2
  heads: 4
pos_weight: 5.0             # BCE weight of the (rare) occupied future pixels
optim:                      # walt.models.optim.OptimConfig
  lr: 1.0e-3
  betas: [0.9, 0.999]
  weight_decay: 0.01
  schedule: cosine          # to 5% of the peak after a linear warm-up
  warmup_steps: 50
  floor: 0.05
  decay_vectors: true       # decay every parameter
compile: false              # torch.compile the network: not worth it on 2 CPU cores (training_precision_cpu.md)
train:                      # the only place for the world model's epochs and batch size
  epochs: 4
  batch_size: 64
workers: 2                  # processes rendering the BEV rasters
num_workers: 0              # DataLoader workers while pretraining
progress: true
