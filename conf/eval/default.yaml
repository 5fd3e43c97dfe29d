# The PDM score (walt.eval): navsim v1.1 PDMS and v2.2 EPDMS on the embedded world's metric caches.
split: test                 # the scored split; its metric caches live in the world's store entry
metric_cache: ${walt_world_path:metric_cache}   # <root>/<split>/<log>/unknown/<token>/metric_cache.pkl; real
                            # logs: a walt-format metric cache of your own (null: no reference/eval stage)
maps: ${walt_world_path:maps}   # lane speed limits for the PDM-Closed reference (null: 15 m/s everywhere)
version: both               # v1 | v2 | both
human_filter: true          # v2: a sub-metric the logged human scores exactly 0 on is set to 1
baselines: [human, constant_velocity]   # scored by the same code, rows beside the agent's
predictions: null           # a plans .npz or {token: (8, 3) poses} pickle to score instead of this
                            # experiment's planner (whose plans stage plan makes)
workers: 2                  # processes
progress: true
