"""``walt-eval``: ``walt-train stage=eval`` with ``version=`` and ``predictions=`` at the top level."""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from walt._conf import config_dir
from walt.cli.train import one_line_errors, run


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="evaluate")
def main(cfg: DictConfig) -> None:
    with one_line_errors("walt-eval"):
        run(cfg)


if __name__ == "__main__":
    main()
