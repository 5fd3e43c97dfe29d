# the embedded world model at scale=tiny (only what differs from world_model/embedded.yaml)
model: {width: 8, d_model: 32, layers: 1, heads: 2}
train: {epochs: 2, batch_size: 16}
