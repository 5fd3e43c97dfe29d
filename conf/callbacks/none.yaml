# Only what a training stage cannot do without: the best-epoch checkpoint of a stage that selects one
# (last.ckpt, for resuming, is always written).
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint   # the stage sets dirpath, monitor, mode, top-k
