# The default callbacks and a deeper model summary at the start of each fit (`callbacks=model_summary`);
# it only watches, so it is not part of any stage's key. Both: `callbacks=[early_stopping,model_summary]`.
defaults:
  - default
  - _self_
model_summary:
  _target_: lightning.pytorch.callbacks.RichModelSummary
  max_depth: 3
