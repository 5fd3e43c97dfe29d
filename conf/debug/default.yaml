# @package _global_
# Debug presets, in lightning-hydra-template's spirit: `walt-train debug=fdr|limit|overfit|profiler ...`.
# Their trainer settings change what is trained, so every training stage keys them (walt.stages.keys.
# training_reads): a debug run's entries are stored under keys of their own, marked `debug` in their
# stage.json and metrics.json, and a normal run never reuses one. The stages that do not train (the
# world, its data, the scored references) are the normal ones, shared.
debug:
  name: default
  trainer:                 # lightning.pytorch.Trainer arguments, on top of conf/trainer/
    detect_anomaly: true   # name the operation that made a NaN or inf in the backward pass
data:
  num_workers: 0           # loader errors in this process, with their traceback
world_model:
  num_workers: 0
hydra:
  verbose: [walt]          # walt's DEBUG lines
