# Tokens from your own world model (README "Your NAVSIM data and your world model"; docs/world.md).
# Either walt-cache encodes every scene with `encoder` into `store`, or you bring a finished store
# (walt.world_model.external.write_token_store / import_navsim_cache). Nothing is trained by walt.
kind: external
name: ???                   # e.g. eponav2 (recorded in the store's manifest)
seed: 0
store: ???                  # the token-store directory (its manifest.json names the world model)
config_hash: null           # the checkpoint the tokens come from (any string); runs check the store carries
                            # it (null: not checked, a warning is logged); walt-cache needs it
encoder: null               # package.module:function, called on each batch of scenes -> (B, M, d_w) tokens
                            # (walt.world_model.external.ENCODER_INPUTS); a module in the current folder works
encoder_args: null          # a mapping: encoder(**encoder_args) is called once and returns the batch callable
grid: null                  # [h, w] when the M tokens are an h x w grid (row-major), for tokens.pool=avg<h>x<w>
                            # and planner.model.cond_pool
progress: true
