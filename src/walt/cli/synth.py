"""``walt-synth``: ``walt-train stage=world`` under its own name (``conf/synth.yaml``); ``preview=N``
renders N scenes."""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from walt._conf import config_dir
from walt.cli.train import one_line_errors, run


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="synth")
def main(cfg: DictConfig) -> None:
    with one_line_errors("walt-synth"):
        run(cfg)


if __name__ == "__main__":
    main()
