# Callbacks of every training stage (world model, Stage 1, Stage 2), as in lightning-hydra-template:
# one entry per callback, `callbacks.<name>=null` drops one. Every stage also writes
# <entry>/checkpoints/last.ckpt atomically after each epoch and every checkpoint_every_n_steps
# (walt.tasks.callbacks.ResumeCheckpoint, always there),
# which an interrupted stage resumes from.
model_checkpoint:           # the best epoch, where a stage selects one (the world model, by val loss):
  _target_: lightning.pytorch.callbacks.ModelCheckpoint   # the stage sets dirpath, monitor, mode, top-k
lr_monitor:                 # needs a logger: with ~logger (no logger) set callbacks=none
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
