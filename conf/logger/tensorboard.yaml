# TensorBoard (the default): <run folder>/tb/<stage>_<experiment>/; `tensorboard --logdir walt-outputs/logs`.
_target_: lightning.pytorch.loggers.TensorBoardLogger
save_dir: ${paths.output_dir}
name: tb
default_hp_metric: false
