# Weights & Biases (pip install -e ".[wandb]"): one wandb run per training stage, named <stage>_<experiment>.
# Offline (nothing sent; `wandb sync <dir>` later): logger.offline=true or WANDB_MODE=offline.
_target_: lightning.pytorch.loggers.WandbLogger
save_dir: ${paths.output_dir}   # <run folder>/wandb/
project: walt
group: ${oc.select:experiment_name,null}
offline: false
log_model: false                # the stage store keeps the checkpoints
