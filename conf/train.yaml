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
  - optional local: default

stage: all          # a registered stage name, or `all` for the chain of the chosen experiment
experiment_name: null   # set by experiment=<name>
seed: 0             # Stage 1 and Stage 2: initialisation, batch order (data.seed follows it), masks, noise;
                    # the plans' starting noise is planner.flow.sample_seed's, the world's world.seed's
checkpoint_every_n_steps: 0   # training stages also write last.ckpt every N steps inside an epoch (0: after
                              # each epoch only); a killed run resumes at that batch (docs/training.md)
