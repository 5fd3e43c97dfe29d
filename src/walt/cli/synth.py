"""``walt-synth``: ``walt-train stage=world`` under its own name (``conf/synth.yaml``); ``preview=N``
renders N scenes."""

from __future__ import annotations

from omegaconf import DictConfig, OmegaConf

from walt.cli.app import hydra_command
from walt.cli.train import run
from walt.utils.config import ConfigError


def generate(cfg: DictConfig) -> None:
    if OmegaConf.select(cfg, "world.kind") != "embedded":
        raise ConfigError(
            f"walt-synth generates the embedded world; world.kind={OmegaConf.select(cfg, 'world.kind')} (data=navsim "
            "reads logs in place) has nothing to generate"
        )
    run(cfg)


main = hydra_command("synth", "walt-synth", generate)


if __name__ == "__main__":
    main()
