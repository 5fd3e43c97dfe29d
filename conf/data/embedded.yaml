# The embedded world's logs, in the stage store under the world's hash (see conf/world/embedded.yaml).
_target_: walt.data.WaltDataModule
splits:
  train:
    logs_dir: ${walt_world:}/navsim_logs/train
    logs: null
    tokens: null
    frame_interval: 1
  val:
    logs_dir: ${walt_world:}/navsim_logs/val
    logs: null
    tokens: null
    frame_interval: 1
  test:
    logs_dir: ${walt_world:}/navsim_logs/test
    logs: null
    tokens: null
    frame_interval: 1
index_dir: ${paths.store}/index
token_store: ${walt_tokens:}            # wm_tokens in every sample, from the token store
token_store_hash: ${walt_world_model_hash:}   # the store must come from this run's world model
shuffle_tokens: false   # the blind control: each scene gets another scene's tokens (experiment=blind)
eval_batch_size: null   # global val/test batch; null: the training stage's batch size
num_workers: 0
num_history_frames: 4
num_future_frames: 10
has_route: true
strict: true            # the embedded world writes no irregular logs: any irregularity is a bug
skip_bad: false
skip_irregular: false
spacing_tolerance_s: 0.1
index_workers: 0
seed: ${seed}
progress: true
