"""``walt-synth``: ``walt-train stage=world`` under its own name (``conf/synth.yaml``); ``preview=N``
renders N scenes."""

from __future__ import annotations

from walt.cli.app import hydra_command
from walt.cli.train import run

main = hydra_command("synth", "walt-synth", run)


if __name__ == "__main__":
    main()
