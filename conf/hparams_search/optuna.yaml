# @package _global_
# Hyperparameter search with Hydra's Optuna sweeper (pip install -e ".[sweep]"), as lightning-hydra-template:
#   walt-train hparams_search=optuna experiment=raw
# Each trial is one run of the chain; walt-train returns `optimized_metric` (a dotted key of the run's
# results.json) to the sweeper. Every trial's entries stay in the store, so a repeated trial is free.
# Choose settings on the val split, never on the test split you report: the default maximises the
# planner's negative val ADE (results.json open_loop.val.ade, minimised); pdms.pdms scores the test split.
defaults:
  - override /hydra/sweeper: optuna
  - override /hydra/sweeper/sampler: tpe

optimized_metric: open_loop.val.ade

hydra:
  mode: MULTIRUN
  sweeper:
    storage: null          # an RDB URL (sqlite:///optuna.db) keeps the study across commands
    study_name: walt
    n_jobs: 1
    direction: minimize
    n_trials: 20
    sampler:
      seed: 1234
      n_startup_trials: 10
    params:
      planner.optim.lr: tag(log, interval(3e-5, 3e-3))
      planner.optim.warmup_steps: choice(0, 100, 500)
      planner.model.hidden: choice(128, 256)
