# walt-train: one entry point for every stage. `walt-train stage=<name> key=value ...`
defaults:
  - _self_
  - paths: default
  - hydra: default
  - world: embedded
  - world_model: embedded
  - tokens: default
  - tokenizer: default
  - planner: default
  - plan: default
  - eval: default
  - data: embedded
  - trainer: cpu
  - callbacks: default
  - logger: tensorboard
  - scale: default
  - experiment: null
  - hparams_search: null
  - optional local: default   # conf/local/default.yaml, if you make one: your machine's settings (git-ignored)
  - debug: null               # debug=fdr|limit|overfit|profiler|default (conf/debug/): keyed, never reused

stage: all          # a registered stage name, or `all` for the chain of the chosen experiment
experiment_name: null   # set by experiment=<name>
seed: 0             # Stage 1 and Stage 2: initialisation, batch order (data.seed follows it), masks, noise;
                    # the plans' starting noise is planner.flow.sample_seed's, the world's world.seed's
checkpoint_every_n_steps: 0   # training stages also write last.ckpt every N steps inside an epoch (0: after
                              # each epoch only); a killed run resumes at that batch (docs/training.md)
optimized_metric: null   # a dotted key of results.json that walt-train returns (hparams_search=optuna)
ckpt_path: null     # a Stage 2 planner checkpoint: stage=plan / eval (walt-eval) plan with it; stage=planner / all
                    # fine-tune it (its weights, a fresh optimiser; keyed by its sha256) (docs/training.md)
