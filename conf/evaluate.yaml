# walt-eval: score plans with NAVSIM's PDM score on the embedded world (or any walt metric cache).
#   walt-eval experiment=walt                 # this experiment's planner, planned on eval.split
#   walt-eval predictions=plans.pkl version=v1
defaults:
  - train
  - _self_

stage: eval
version: both        # v1 (PDMS) | v2 (EPDMS) | both
predictions: null    # {token: (8, 3) poses} pickle; null: plan with the experiment's planner
eval:
  version: ${version}
  predictions: ${predictions}
