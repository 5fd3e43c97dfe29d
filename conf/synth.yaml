# walt-synth: generate the embedded world (walt-train stage=world under its own name).
defaults:
  - train
  - _self_

stage: world
preview: 0           # render this many scenes to PNG in the run folder
world:
  preview: ${preview}

hydra:
  help:
    app_name: walt-synth
    header: |
      walt-synth: generate the embedded driving world (NAVSIM-format logs, maps, metric caches) into the stage store.

      Usage: walt-synth [preview=N] [scale=tiny|default|paper] [world.<key>=value ...]
        preview=N            render N scenes to PNG in the run folder (default 0)
        world.seed=S         another world (the default is world.seed=0)
        world.logs.train=N   logs per split (also world.logs.val, world.logs.test)
        world.workers=N      generator processes (the world does not depend on it)
      Example: walt-synth scale=tiny preview=8
    footer: |
      The world lands in ${paths.store}/world/<hash>/ (docs/world.md); every walt-train override applies.
    template: |
      ${hydra.help.header}
      == Config groups ==
      $APP_CONFIG_GROUPS

      ${hydra.help.footer}
