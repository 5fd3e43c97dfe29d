# NAVSIM / OpenScene logs on disk: $OPENSCENE_DATA_ROOT/navsim_logs/<data_split>/<log>.pkl
# Each split takes every log of `logs_dir`, or the `logs` listed (a list or a file), optionally
# narrowed to `tokens` (a list, or a navsim scene-filter YAML such as navtrain.yaml). Splits must
# not share a log. Set `val` to a list of held-out trainval logs to validate on real data.
defaults:
  - override /world@_global_.world: navsim
_target_: walt.data.WaltDataModule
splits:
  train:
    logs_dir: ${paths.openscene}/navsim_logs/trainval
    logs: null
    tokens: null
    frame_interval: 1
  val: null
  test:
    logs_dir: ${paths.openscene}/navsim_logs/test
    logs: null
    tokens: null
    frame_interval: 1
    num_future_frames: null   # this split only (null: num_future_frames below); navsim's two-stage splits: 8
index_dir: ${paths.store}/index
token_store: ${walt_tokens:}    # world_model=external world_model.store=<dir>: your world model's token store
token_store_hash: ${walt_world_model_hash:}   # the store must carry world_model.config_hash (when set)
shuffle_tokens: false   # the blind control: each scene gets another scene's tokens (experiment=blind)
eval_batch_size: null   # global val/test batch; null: the training stage's batch size
num_workers: 0
num_history_frames: 4   # navsim SceneFilter
num_future_frames: 10
has_route: true
strict: false           # true: short logs and irregular frame spacing are errors
skip_bad: false         # true: skip (and count) scenes with malformed frames instead of failing
skip_irregular: false   # true: skip (and count) scenes spanning a frame gap that is not 0.5 s
spacing_tolerance_s: 0.1
index_workers: 0        # processes that parse logs while an index is built
seed: ${seed}
progress: true
