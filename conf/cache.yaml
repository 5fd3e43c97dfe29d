# walt-cache: encode every scene into the token store (walt-train stage=tokens under its own name),
# with the embedded world model or with your own (world_model=external world_model.encoder=module:function).
defaults:
  - train
  - _self_

stage: tokens

hydra:
  help:
    app_name: walt-cache
    header: |
      walt-cache: encode every scene of every split with the frozen world model into the token store
      (embedded: the world model's, which walt-synth and walt-train stage=world_model build first; your own:
      any importable callable, on your NAVSIM logs).

      Usage: walt-cache [scale=tiny|default|paper] [tokens.<key>=value ...]
             walt-cache data=navsim world_model=external world_model.name=NAME world_model.store=DIR
                        world_model.config_hash=CKPT world_model.encoder=package.module:function [...]
             walt-cache verify <token-store directory>     recompute and check every shard's sha256
             walt-cache --force [...]                       encode every scene again (tokens.rebuild=true)
        tokens.dtype=float16|float32   stored precision (default float16)
        tokens.pool=null|mean|avg4x4   store the grid as it is, its mean, or pooled to 4 x 4
        tokens.batch_size=N            scenes per encoder batch
        world_model.encoder=M:F        your world model: F(batch) -> (B, M, d_w) tokens; encoder_args={...}
                                       makes F a factory called once; only scenes the store lacks are
                                       encoded (an interrupted run resumes, a new split is added)
        world_model.grid=[h,w]         the tokens' grid, for tokens.pool and planner.model.cond_pool
      A damaged store (a shard or the manifest no longer matches what was written) is repaired by
      walt-cache itself: the intact shards before the damage are kept and the rest is encoded again.
      Example: walt-cache scale=tiny && walt-cache verify walt-outputs/store/tokens/<hash>
    footer: |
      The store lands in ${paths.store}/tokens/<hash>/ (docs/world.md); every walt-train override applies.
    template: |
      ${hydra.help.header}
      == Config groups ==
      $APP_CONFIG_GROUPS

      ${hydra.help.footer}
