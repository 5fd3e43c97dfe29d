"""The world-model token store: the interface between any world model and WALT.

A directory with ``manifest.json`` and float16 ``.npy`` shards, read through memory maps::

    {"format": "walt-token-store", "version": 1,
     "world_model": {"name": str, "config_hash": str},
     "splits": [str], "dtype": "float16", "token_shape": [M, d_w], "grid": [h, w] | null,
     "storage": {"pool": null | "mean" | "avg<h>x<w>", "source_tokens": [M0, d_w]},
     "rows": N, "shards": [{"file": "tokens-00000.npy", "rows": [start, end], "sha256": hex}],
     "tokens": {scene_token: row}, "row_map_sha256": hex, "split_rows": {split: [start, end]}}

Stores are written by ``walt.data.token_store_writer`` (appending, resuming, repairing); this
module holds the format and the reader.

Opening a store checks it before any row is read: the row map must be a bijection onto the rows and
match the digest the writer recorded, split ranges must lie inside the rows, and every shard's
sha256 must match (computed on first use and remembered in ``verified.json`` by size, mtime and
inode, so it is paid once). Anything else is a ``TokenStoreError`` naming the file or the scene;
files that no longer match what the writer recorded are a ``TokenStoreDamaged``, which
``walt.data.token_store_writer.repair_store`` turns back into a store under construction that keeps
every intact shard before the first damaged one (``walt-cache`` does this itself).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from walt.utils.io import atomic_write_json

FORMAT = "walt-token-store"
VERSION = 1
MANIFEST, PROGRESS = "manifest.json", "progress.json"
VERIFIED = "verified.json"  # shards whose sha256 was checked, by size and mtime: checked once, not per run
SHARD_BYTES = 1 << 30


class TokenStoreError(ValueError):
    """A token store that cannot be used as it is; the message names the file or scene token."""


class TokenStoreDamaged(TokenStoreError):
    """The store's files do not match what its writer recorded: a shard's checksum, shape or rows, or
    the row map. ``repair_store`` keeps what is intact; a store of another world model is not damaged."""


REPAIR = (
    "run walt-cache with this run's options to repair it (with world_model.encoder for a store of your own "
    "world model): it re-encodes from the first damaged shard; walt-cache --force re-encodes everything"
)


def sha256_file(path: str | Path, chunk: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def pool_tokens(tokens: np.ndarray, grid: tuple[int, int] | None, pool: str | None) -> np.ndarray:
    """(B, M, d) -> pooled tokens: ``"mean"`` (B, 1, d) or ``"avg<h>x<w>"`` average-pooled on the grid."""
    if pool is None:
        return tokens
    if pool == "mean":
        return tokens.mean(axis=1, keepdims=True)
    if pool.startswith("avg") and grid is not None:
        h, w = (int(v) for v in pool[3:].split("x"))
        gh, gw = grid
        if gh % h or gw % w:
            raise TokenStoreError(f"cannot pool a {gh}x{gw} grid to {h}x{w}")
        b, _, d = tokens.shape
        x = tokens.reshape(b, h, gh // h, w, gw // w, d).mean(axis=(2, 4))
        return x.reshape(b, h * w, d)
    raise TokenStoreError(f"unknown pooling {pool!r} (use null, 'mean' or 'avg<h>x<w>' on a grid)")


def row_map_digest(mapping: dict[str, int]) -> str:
    """sha256 of the scene tokens in row order: what a changed scene -> row entry is caught by."""
    ordered = sorted(mapping, key=mapping.__getitem__)
    return hashlib.sha256("\n".join(ordered).encode()).hexdigest()


def _pooled_grid(grid, pool):
    if grid is None or pool is None:
        return grid
    if pool == "mean":
        return [1, 1]
    return [int(v) for v in pool[3:].split("x")]


class TokenStore:
    """A finished store, opened read-only through memory maps (a ``walt.data.tokens.TokenSource``),
    checked when opened (module docstring)."""

    def __init__(self, root: str | Path, expected_hash: str | None = None):
        self.root = Path(root)
        path = self.root / MANIFEST
        if not path.is_file():
            raise TokenStoreError(f"{path}: no token store here (build it with walt-cache)")
        try:
            self.manifest = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise TokenStoreDamaged(f"{path}: unreadable manifest ({e}); {REPAIR}") from None
        m = self.manifest
        if m.get("format") != FORMAT or m.get("version") != VERSION:
            raise TokenStoreError(f"{path}: not a {FORMAT} v{VERSION} manifest")
        got = m["world_model"]["config_hash"]
        if expected_hash is not None and got != expected_hash:
            raise TokenStoreError(
                f"{path}: tokens of world model {m['world_model']['name']} with config hash {got}, but this run's "
                f"world model has {expected_hash}: the tokens are stale; rebuild them with walt-cache"
            )
        self.token_shape = tuple(m["token_shape"])
        self.grid = tuple(m["grid"]) if m["grid"] else None
        try:
            self._row = m["tokens"]
            self._shards, self._starts = [], []
            expected_rows = 0
            for shard in m["shards"]:
                file = self.root / shard["file"]
                start, end = shard["rows"]
                if start != expected_rows:
                    raise TokenStoreDamaged(f"{file}: rows start at {start}, expected {expected_rows}")
                try:
                    arr = np.load(file, mmap_mode="r")
                except (OSError, ValueError) as e:
                    raise TokenStoreDamaged(f"{file}: unreadable shard ({e})") from None
                if arr.shape != (end - start, *self.token_shape) or arr.dtype != np.dtype(m["dtype"]):
                    raise TokenStoreDamaged(
                        f"{file}: holds {arr.dtype} {arr.shape}, the manifest says "
                        f"{m['dtype']} {(end - start, *self.token_shape)}"
                    )
                self._shards.append(arr)
                self._starts.append(start)
                expected_rows = end
            if expected_rows != m["rows"] or len(self._row) != m["rows"]:
                raise TokenStoreDamaged(
                    f"{path}: {m['rows']} rows in the manifest, {expected_rows} in the shards, "
                    f"{len(self._row)} scene tokens"
                )
            self._starts = np.array(self._starts + [expected_rows])
            self._check_row_map(path)
            self._check_shards()
        except TokenStoreDamaged as e:
            raise TokenStoreDamaged(f"{e}; {REPAIR}") from None

    def _check_row_map(self, path: Path) -> None:
        n, m = len(self), self.manifest
        try:
            rows = np.fromiter((int(r) for r in self._row.values()), dtype=np.int64, count=len(self._row))
        except (TypeError, ValueError) as e:
            raise TokenStoreDamaged(f"{path}: the row map holds a row that is not an integer ({e})") from None
        outside = np.flatnonzero((rows < 0) | (rows >= n))
        if len(outside):
            token = list(self._row)[outside[0]]
            raise TokenStoreDamaged(f"{path}: scene {token} maps to row {rows[outside[0]]}, outside the {n} rows")
        counts = np.bincount(rows, minlength=n)  # as many entries as rows: no duplicate means a bijection
        if (counts > 1).any():
            row = int(np.flatnonzero(counts > 1)[0])
            scenes = [t for t, r in self._row.items() if int(r) == row]
            raise TokenStoreDamaged(
                f"{path}: row {row} belongs to {len(scenes)} scenes ({', '.join(scenes[:3])}), not 1"
            )
        if "row_map_sha256" in m and row_map_digest(self._row) != m["row_map_sha256"]:
            raise TokenStoreDamaged(f"{path}: the row map is not the one written (scene -> row entries were changed)")
        for split, (start, end) in (m.get("split_rows") or {}).items():
            if not 0 <= start <= end <= n:
                raise TokenStoreDamaged(f"{path}: split {split} spans rows [{start}, {end}), outside the {n} rows")

    def _check_shards(self, remembered: bool = True) -> None:
        """Every shard's sha256 against the manifest, skipping (``remembered``) the shards already
        checked at this size and mtime."""
        cache_path = self.root / VERIFIED
        try:
            cache = json.loads(cache_path.read_text()) if remembered and cache_path.is_file() else {}
        except json.JSONDecodeError:
            cache = {}
        changed = False
        for shard in self.manifest["shards"]:
            file = self.root / shard["file"]
            st = file.stat()
            seen = {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "inode": st.st_ino, "sha256": shard["sha256"]}
            if cache.get(shard["file"]) == seen:
                continue
            if sha256_file(file) != shard["sha256"]:
                raise TokenStoreDamaged(f"{file}: checksum mismatch (the shard is corrupted or was replaced)")
            cache[shard["file"]] = seen
            changed = True
        if changed:
            with contextlib.suppress(OSError):  # a read-only store: checked again next time
                atomic_write_json(cache_path, cache)

    def __len__(self) -> int:
        return int(self.manifest["rows"])

    def __getstate__(self) -> dict:  # spawned workers reopen the memory maps instead of copying them
        return {"root": self.root, "expected_hash": self.config_hash}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["root"], state["expected_hash"])

    @property
    def config_hash(self) -> str:
        return self.manifest["world_model"]["config_hash"]

    def rows(self, tokens: Sequence[str]) -> np.ndarray:
        try:
            return np.array([self._row[str(t)] for t in tokens], dtype=np.int64)
        except KeyError as e:
            raise KeyError(f"scene {e.args[0]}: not in the token store {self.root}") from None

    def content_digest(self, rows: np.ndarray, tokens: Sequence[str]) -> str:
        """sha256 identifying what ``rows`` (the rows of scenes ``tokens``) hold: each scene with its shard's
        sha256 and its place in the shard, plus the dtype and shape. It changes when the store is rebuilt
        with other tokens for these scenes, not when other scenes are added (new rows go to new shards)."""
        rows = np.asarray(rows, dtype=np.int64)
        shard = np.searchsorted(self._starts, rows, side="right") - 1
        sums = [s["sha256"] for s in self.manifest["shards"]]
        h = hashlib.sha256(json.dumps([self.manifest["dtype"], list(self.token_shape)]).encode())
        for token, k, row in sorted(zip((str(t) for t in tokens), shard.tolist(), rows.tolist(), strict=True)):
            h.update(f"{token} {sums[k]} {row - self._starts[k]}\n".encode())
        return h.hexdigest()

    def read(self, rows: np.ndarray) -> np.ndarray:
        """(B, M, d_w) tokens of ``rows`` (in that order), gathered from the memory-mapped shards."""
        rows = np.asarray(rows, dtype=np.int64)
        shard = np.searchsorted(self._starts, rows, side="right") - 1
        first = int(shard[0]) if len(rows) else 0
        if len(rows) and (shard == first).all():  # the common case: one fancy-indexed copy
            return self._shards[first][rows - self._starts[first]]
        order = np.argsort(shard, kind="stable")
        sorted_shard = shard[order]
        cuts = np.flatnonzero(np.diff(sorted_shard)) + 1
        out = np.empty((len(rows), *self.token_shape), dtype=np.dtype(self.manifest["dtype"]))
        for group in np.split(order, cuts):
            k = shard[group[0]]
            out[group] = self._shards[k][rows[group] - self._starts[k]]
        return out

    def verify(self) -> None:
        """Recompute every shard's sha256, whatever was checked before; raise naming the first that differs."""
        try:
            self._check_shards(remembered=False)
        except TokenStoreDamaged as e:
            raise TokenStoreDamaged(f"{e}; {REPAIR}") from None


def store_size_bytes(scenes: int, tokens: int, width: int, dtype: str = "float16") -> int:
    return scenes * tokens * width * np.dtype(dtype).itemsize


__all__ = ["TokenStore", "TokenStoreDamaged", "TokenStoreError", "pool_tokens", "store_size_bytes"]
