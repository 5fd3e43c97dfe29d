# Only what a training stage cannot do without: its checkpoint (resume, reload, export).
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  save_last: true
  save_top_k: 0
