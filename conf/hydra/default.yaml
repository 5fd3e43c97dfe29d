# Run folders are unique to the microsecond; sweep sub-folders are named by their overrides.
run:
  dir: ${paths.log_dir}/${stage}/runs/${now:%Y-%m-%d_%H-%M-%S_%f}
sweep:
  dir: ${paths.log_dir}/${stage}/multiruns/${now:%Y-%m-%d_%H-%M-%S_%f}
  subdir: ${hydra.job.override_dirname}
job:
  chdir: false
  config:
    override_dirname:
      exclude_keys: [stage, trainer, trainer.devices, trainer.strategy, paths.root, paths.store, paths.openscene,
        paths.log_dir, data.progress, data.index_workers, data.num_workers, eval.progress, eval.workers, plan.progress,
        world_model.num_workers, checkpoint_every_n_steps,
        world.progress, world_model.progress, trainer.enable_progress_bar]
help:
  app_name: walt-train
  header: |
    walt-train: World-Model-Aligned Latent Trajectories (WALT) on NAVSIM-format data.

    Usage: walt-train [stage=<name>] [experiment=<name>] [scale=tiny|default|paper] [key=value ...]
           walt-train -m experiment=a,b seed=0,1,2      (Hydra multirun sweep)
  footer: |
    Stages (stage=<name>):
    ${walt_stages:}

    Outputs: stage results in ${paths.store}/<stage>/<hash>/, run folders in ${paths.log_dir}.
    Show the composed config: walt-train --cfg job [overrides]
  template: |
    ${hydra.help.header}
    == Config groups ==
    $APP_CONFIG_GROUPS

    == Seeds ==
    seed (Stage 1 and Stage 2 of a run; data.seed follows it), planner.flow.sample_seed (the plans'
    starting noise), world.seed (the embedded world), world_model.seed (the embedded world model)

    ${hydra.help.footer}
