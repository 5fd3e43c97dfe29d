"""``walt-cache``: ``walt-train stage=tokens`` under its own name; ``walt-cache verify DIR`` checks a store."""

from __future__ import annotations

import sys

from walt.cli.train import main as train_main


def main() -> None:
    args = sys.argv[1:]
    if args[:1] == ["verify"]:
        from walt.data.token_store import TokenStore, TokenStoreError

        if len(args) != 2:
            sys.exit("usage: walt-cache verify <token-store directory>")
        try:
            store = TokenStore(args[1])
            store.verify()
        except TokenStoreError as e:
            sys.exit(f"walt-cache verify: {e}")
        print(f"{args[1]}: {len(store)} scenes, {len(store.manifest['shards'])} shards, every checksum matches")
        return
    if not any(a.startswith("stage=") for a in args) and not any(a.startswith("-") for a in args):
        args.insert(0, "stage=tokens")
    sys.argv = [sys.argv[0], *args]
    train_main()


if __name__ == "__main__":
    main()
