# The embedded world model (walt.world_model): a BEV-history encoder to an 8 x 8 grid of d_w = 128
# tokens, pretrained to predict the next 2 s of BEV on the train split (val selects), then frozen.
kind: embedded
name: walt-bev-world-model
seed: 0                     # world_model.seed: one frozen teacher for every variant and seed of a grid
grid: {size: 64, resolution: 1.0, x_min: -16.0}   # 64 x 64 m, 16 m behind to 48 m ahead of the rear axle
model: {in_channels: 15, out_channels: 12, raster: 64, grid: 8, width: 16, d_model: 128, layers: 2, heads: 4}
train: {epochs: 4, batch_size: 64, lr: 1.0e-3, weight_decay: 0.01, pos_weight: 5.0, warmup_steps: 50}
workers: 2                  # processes rendering the BEV rasters
num_workers: 0              # DataLoader workers while pretraining
progress: true
