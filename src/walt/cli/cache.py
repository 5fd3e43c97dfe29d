"""``walt-cache``: ``walt-train stage=tokens`` under its own name (``conf/cache.yaml``); ``walt-cache verify
DIR`` checks a store; ``walt-cache --force`` (``tokens.rebuild=true``) encodes every scene again."""

from __future__ import annotations

import sys

from walt.cli.app import hydra_command
from walt.cli.train import run


def main() -> None:
    args = sys.argv[1:]
    if args[:1] == ["verify"]:
        verify(args[1:])
        return
    if "--force" in args:  # Hydra has no flags of its own kind: the same as tokens.rebuild=true
        sys.argv = [sys.argv[0], *(a for a in args if a != "--force"), "tokens.rebuild=true"]
    encode()


def verify(argv: list[str]) -> None:
    """``walt-cache verify STORE``: open a token store and check every shard's checksum."""
    import argparse

    from walt.data.token_store import TokenStore, TokenStoreError

    parser = argparse.ArgumentParser(prog="walt-cache verify", description=verify.__doc__.split(": ", 1)[1])
    parser.add_argument("store", help="a token store directory (with manifest.json)")
    store_dir = parser.parse_args(argv).store
    try:
        store = TokenStore(store_dir)
        store.verify()
    except TokenStoreError as e:
        print(f"walt-cache verify: error: {e}", file=sys.stderr)
        sys.exit(2)
    print(f"{store_dir}: {len(store)} scenes, {len(store.manifest['shards'])} shards, every checksum matches")


encode = hydra_command("cache", "walt-cache", run)


if __name__ == "__main__":
    main()
