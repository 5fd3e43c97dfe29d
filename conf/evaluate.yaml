# walt-eval: score plans with NAVSIM's PDM score on the embedded world (or any walt metric cache).
#   walt-eval experiment=walt                 # this experiment's planner, planned on eval.split
#   walt-eval predictions=plans.npz version=v1
defaults:
  - train
  - _self_

stage: eval
version: both        # v1 (PDMS) | v2 (EPDMS) | both
predictions: null    # a plans .npz or {token: (8, 3) poses} pickle; null: the experiment's planner
eval:
  version: ${version}
  predictions: ${predictions}

hydra:
  help:
    app_name: walt-eval
    header: |
      walt-eval: score plans with NAVSIM's PDM score (v1.1 PDMS, v2 EPDMS) against the metric caches
      (walt-train stage=eval under its own name).

      Usage: walt-eval [experiment=<name>] [predictions=FILE] [version=v1|v2|both] [eval.<key>=value ...]
        experiment=<name>    plan eval.split with that experiment's planner (building it if needed)
        predictions=FILE     score a plans .npz or a {token: (8, 3) poses} pickle instead
        version=v1|v2|both   PDMS, EPDMS or both (default both)
        eval.split=test      the split to score; eval.workers=N processes
      Example: walt-eval experiment=walt scale=tiny version=v1
    footer: |
      Scores land in ${paths.store}/eval/<hash>/ and the run folder's eval/table.md (docs/evaluation.md).
    template: |
      ${hydra.help.header}
      == Config groups ==
      $APP_CONFIG_GROUPS

      ${hydra.help.footer}
