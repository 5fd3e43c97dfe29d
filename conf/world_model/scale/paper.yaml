# the embedded world model at scale=paper (only what differs from world_model/embedded.yaml)
grid: {size: 128, resolution: 0.5}
model: {width: 64, d_model: 256, layers: 4, heads: 8}
train: {epochs: 30, batch_size: 256}
