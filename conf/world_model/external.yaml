# Tokens from your own world model, written into a token store with walt.world_model.external
# (see README "Using your own world model"). Nothing is trained or encoded by walt.
kind: external
name: ???                   # e.g. eponav2
seed: 0
store: ???                  # the token-store directory (its manifest.json names the world model)
config_hash: null           # the hash the store must carry (null: not checked, a warning is logged)
