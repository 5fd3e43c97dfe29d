# How the frozen world model's tokens are stored (walt.data.token_store).
dtype: float16
pool: null                  # null, "mean", or "avg<h>x<w>" (e.g. avg4x4) to store pooled grids
shard_rows: null            # rows per shard; null: about 1 GiB per shard
batch_size: 256             # scenes encoded per batch
rebuild: false              # encode every scene again even if the store is complete (walt-cache --force);
                            # a damaged store is repaired without it (intact shards kept)
