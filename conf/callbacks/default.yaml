# Callbacks of every training stage (world model, Stage 1, Stage 2), as in lightning-hydra-template:
# one entry per callback, `callbacks.<name>=null` drops one. The stage points model_checkpoint at
# its store entry (dirpath) and, where it selects an epoch (the world model), sets monitor/mode/top-k.
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  save_last: true           # <entry>/checkpoints/last.ckpt: what an interrupted stage resumes from
  save_top_k: 0
lr_monitor:                 # needs a logger: with logger=null set callbacks=none
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
