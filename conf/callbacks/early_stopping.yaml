# The default callbacks and Lightning's early stopping (`callbacks=early_stopping`): a training stage stops
# when its val ADE has not improved for `patience` validations. Stage 1 and Stage 2 log val/ade; the world
# model does not (it keeps its best epoch by val loss), so `strict: false` leaves it to its epochs. It
# changes what is trained, so its settings are part of every training stage's key.
defaults:
  - default
  - _self_
early_stopping:
  _target_: lightning.pytorch.callbacks.EarlyStopping
  monitor: val/ade
  mode: min
  patience: 5
  min_delta: 0.0
  strict: false
  check_on_train_epoch_end: false   # after validation, where val/ade is
