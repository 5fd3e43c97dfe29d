# Stage plan: the trained planner's plans for one split, no scoring (walt-train stage=plan plan.split=test).
# The chain runs it before eval, which scores these same plans where a metric cache exists.
split: ${eval.split}        # a configured split of data.splits (on real logs: data.splits.test = navtest,
                            # a private test set, ...); it needs world-model tokens, no metric cache
batch_size: 256             # scenes per planning batch
noise: scene                # each plan's starting noise keyed per scene (the paper) | ours: log (one noise for
                            # all scenes of a log) | zero (z_0 = 0); experiments/results/ec_decomposition.md
progress: true
export:                     # navsim's submission pickle of these plans; needs navsim's devkit importable
  path: null                # here (else the plans .npz in the run folder and the adapter command are logged)
  version: v2               # v1 (navsim v1.1 keys: predictions) | v2 (first/second_stage_predictions)
  team_name: ""
  authors: []
  email: ""
  institution: ""
  country: ""
