# lightning.pytorch.Trainer arguments shared by every training stage. Epochs are each stage's own
# (world_model.train.epochs, tokenizer.train.epochs, planner.train.epochs), not set here; each stage
# trains inside its stage-store entry (its default_root_dir).
_target_: lightning.pytorch.Trainer
accelerator: cpu
devices: 1
num_nodes: 1
strategy: auto
precision: 32-true
log_every_n_steps: 10
deterministic: false
enable_progress_bar: true
