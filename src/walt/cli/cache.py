"""``walt-cache``: ``walt-train stage=tokens`` under its own name (``conf/cache.yaml``); ``walt-cache verify
DIR`` checks a store; ``walt-cache --force`` (``tokens.rebuild=true``) encodes every scene again."""

from __future__ import annotations

import sys

from walt.cli.app import hydra_command
from walt.cli.train import run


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
    if "--force" in args:  # Hydra has no flags of its own kind: the same as tokens.rebuild=true
        sys.argv = [sys.argv[0], *(a for a in args if a != "--force"), "tokens.rebuild=true"]
    encode()


encode = hydra_command("cache", "walt-cache", run)


if __name__ == "__main__":
    main()
