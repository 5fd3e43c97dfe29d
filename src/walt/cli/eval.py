"""``walt-eval``: ``walt-train stage=eval`` with ``version=`` and ``predictions=`` at the top level."""

from __future__ import annotations

from walt.cli.app import hydra_command
from walt.cli.train import run

main = hydra_command("evaluate", "walt-eval", run)


if __name__ == "__main__":
    main()
