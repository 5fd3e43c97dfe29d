"""``walt-synth``: ``walt-train stage=world`` under its own name; ``preview=N`` renders N scenes."""

from __future__ import annotations

import sys

from walt.cli.train import main as train_main


def main() -> None:
    args = [f"world.{a}" if a.startswith("preview=") else a for a in sys.argv[1:]]
    if not any(a.startswith("stage=") for a in args) and not any(a.startswith("-") for a in args):
        args.insert(0, "stage=world")
    sys.argv = [sys.argv[0], *args]
    train_main()


if __name__ == "__main__":
    main()
