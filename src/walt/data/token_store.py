"""The world-model token store: the interface between any world model and WALT.

A directory with ``manifest.json`` and float16 ``.npy`` shards, read through memory maps::

    {"format": "walt-token-store", "version": 1,
     "world_model": {"name": str, "config_hash": str},
     "splits": [str], "dtype": "float16", "token_shape": [M, d_w], "grid": [h, w] | null,
     "storage": {"pool": null | "mean" | "avg<h>x<w>", "source_tokens": [M0, d_w]},
     "rows": N, "shards": [{"file": "tokens-00000.npy", "rows": [start, end], "sha256": hex}],
     "tokens": {scene_token: row}, "row_map_sha256": hex, "split_rows": {split: [start, end]}}

Writers append rows shard by shard; each shard is written atomically and recorded in
``progress.json`` with its sha256 and scene tokens, so an interrupted write resumes after the
last complete shard without duplicate or missing rows. The manifest is written last.

Opening a store checks it before any row is read: the row map must be a bijection onto the rows and
match the digest the writer recorded, split ranges must lie inside the rows, and every shard's
sha256 must match (computed on first use and remembered in ``verified.json`` by size, mtime and
inode, so it is paid once). Anything else is a ``TokenStoreError`` naming the file or the scene;
files that no longer match what the writer recorded are a ``TokenStoreDamaged``, which
``repair_store`` turns back into a store under construction that keeps every intact shard before
the first damaged one, so the writer re-encodes only the rest (``walt-cache`` does this itself).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from walt.utils.io import atomic_open, atomic_write_json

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


class TokenStoreWriter:
    """Append (scene token, tokens) rows to a store under construction in ``root``.

    Rows must be appended in a deterministic order: on reopening, the writer reports how many rows
    are already stored (``rows_done``) and the caller skips that many.
    """

    def __init__(
        self,
        root: str | Path,
        *,
        name: str,
        config_hash: str,
        token_shape: Sequence[int],
        grid: Sequence[int] | None = None,
        pool: str | None = None,
        dtype: str = "float16",
        shard_rows: int | None = None,
    ):
        self.root = Path(root)
        if grid is not None and int(np.prod(grid)) != int(token_shape[0]):
            raise TokenStoreError(
                f"{self.root}: a {grid[0]} x {grid[1]} token grid has {int(np.prod(grid))} cells, but the world "
                f"model gives {token_shape[0]} tokens per scene (world_model.grid)"
            )
        self.root.mkdir(parents=True, exist_ok=True)
        shape = pool_tokens(np.zeros((1, *token_shape), np.float32), tuple(grid) if grid else None, pool).shape[1:]
        self.token_shape = tuple(int(v) for v in shape)
        self.dtype = np.dtype(dtype)
        if shard_rows is None:  # about 1 GiB per shard: few shards, so most batches are one fancy-indexed copy
            shard_rows = max(1, SHARD_BYTES // (int(np.prod(self.token_shape)) * self.dtype.itemsize))
        if int(shard_rows) < 1:
            raise TokenStoreError(f"{self.root}: shard_rows={shard_rows}, expected at least 1 row per shard")
        self.meta = {
            "name": name,
            "config_hash": config_hash,
            "grid": list(grid) if grid else None,
            "pool": pool,
            "dtype": dtype,
            "source_tokens": list(token_shape),
            "shard_rows": int(shard_rows),
        }
        progress = self.root / PROGRESS
        if progress.is_file():
            state = json.loads(progress.read_text())
            if state["meta"] != self.meta:
                raise TokenStoreError(f"{progress}: a different store is under construction here ({state['meta']})")
            self.shards, self.split_rows = state["shards"], state["split_rows"]
        else:
            self.shards, self.split_rows = [], {}
        intact = [s for s in self.shards if _intact(self.root, s)]  # a shard is only trusted if it still is
        if len(intact) < len(self.shards):
            kept = repair_store(self.root)
            logging.getLogger(__name__).warning(
                "%s: a shard of the store under construction is damaged; the %d rows before it are kept, the rest "
                "is written again",
                self.root,
                kept,
            )
            state = json.loads(progress.read_text())
            self.shards, self.split_rows = state["shards"], state["split_rows"]
        self.rows_done = self.shards[-1]["rows"][1] if self.shards else 0
        self._buf_tokens: list[str] = []
        self._buf: list[np.ndarray] = []

    @classmethod
    def reopen(cls, root: str | Path) -> TokenStoreWriter:
        """The writer of the store under construction in ``root``, with the options it was started with."""
        meta = json.loads((Path(root) / PROGRESS).read_text())["meta"]
        return cls(
            root,
            name=meta["name"],
            config_hash=meta["config_hash"],
            token_shape=meta["source_tokens"],
            grid=meta["grid"],
            pool=meta["pool"],
            dtype=meta["dtype"],
            shard_rows=meta["shard_rows"],
        )

    def _save_progress(self) -> None:
        atomic_write_json(
            self.root / PROGRESS, {"meta": self.meta, "shards": self.shards, "split_rows": self.split_rows}
        )

    def mark_split(self, split: str, start: int, end: int) -> None:
        self.split_rows[split] = [int(start), int(end)]

    def append(self, tokens: Sequence[str], values: np.ndarray) -> None:
        values = pool_tokens(
            np.asarray(values), tuple(self.meta["grid"]) if self.meta["grid"] else None, self.meta["pool"]
        )
        if values.shape[1:] != self.token_shape or len(values) != len(tokens):
            raise TokenStoreError(f"expected {len(tokens)} rows of tokens {self.token_shape}, got {values.shape}")
        if not np.isfinite(values).all():
            bad = [tokens[i] for i in np.flatnonzero(~np.isfinite(values).reshape(len(values), -1).all(1))]
            raise TokenStoreError(f"scene {bad[0]}: non-finite world-model tokens")
        self._buf_tokens += list(tokens)
        self._buf.append(values.astype(self.dtype))
        while len(self._buf_tokens) >= self.meta["shard_rows"]:
            self._flush(self.meta["shard_rows"])

    def _flush(self, rows: int | None = None) -> None:
        """Write the first ``rows`` buffered rows (all of them by default) as the next shard."""
        if not self._buf_tokens:
            return
        data = np.concatenate(self._buf)
        rows = len(data) if rows is None else rows
        data, rest = data[:rows], data[rows:]
        tokens, self._buf_tokens = self._buf_tokens[:rows], self._buf_tokens[rows:]
        self._buf = [rest] if len(rest) else []
        start = self.rows_done
        name = f"tokens-{len(self.shards):05d}.npy"
        with atomic_open(self.root / name, "wb") as f:
            np.save(f, data)
        shard = {
            "file": name,
            "rows": [start, start + len(data)],
            "sha256": sha256_file(self.root / name),
            "tokens": tokens,
        }
        self.shards.append(shard)
        self.rows_done += len(data)
        self._save_progress()

    def close(self, splits: Sequence[str]) -> Path:
        """Flush, then write the manifest; returns its path."""
        self._flush()
        mapping = {}
        for shard in self.shards:
            for k, token in enumerate(shard["tokens"]):
                if token in mapping:
                    raise TokenStoreError(f"scene {token} was written twice")
                mapping[token] = shard["rows"][0] + k
        manifest = {
            "format": FORMAT,
            "version": VERSION,
            "world_model": {"name": self.meta["name"], "config_hash": self.meta["config_hash"]},
            "splits": list(splits),
            "dtype": self.dtype.name,
            "token_shape": list(self.token_shape),
            "grid": _pooled_grid(self.meta["grid"], self.meta["pool"]),
            "storage": {"pool": self.meta["pool"], "source_tokens": self.meta["source_tokens"]},
            "rows": self.rows_done,
            "shards": [{k: s[k] for k in ("file", "rows", "sha256")} for s in self.shards],
            "split_rows": self.split_rows,
            "tokens": mapping,
            "row_map_sha256": row_map_digest(mapping),
        }
        atomic_write_json(self.root / MANIFEST, manifest)
        return self.root / MANIFEST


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


def stored_tokens(root: str | Path) -> list[str]:
    """The scene tokens already written to the store at ``root`` (complete shards of a store under
    construction, or of a finished one that is being extended), in row order; ``[]`` for none."""
    root = Path(root)
    if (root / PROGRESS).is_file():
        state = json.loads((root / PROGRESS).read_text())
        return [t for shard in state["shards"] for t in shard["tokens"]]
    if (root / MANIFEST).is_file():
        raise TokenStoreError(f"{root}: a finished store without {PROGRESS}: it cannot be extended")
    return []


def clear_store(root: str | Path) -> None:
    """Delete every file a writer writes in ``root`` (the manifest, the progress, the checks, the
    shards): the next writer starts from nothing. Other files are left alone."""
    root = Path(root)
    for file in [*(root / n for n in (MANIFEST, PROGRESS, VERIFIED)), *root.glob("tokens-*.npy")]:
        file.unlink(missing_ok=True)


def _intact(root: Path, shard: dict) -> bool:
    file = root / shard["file"]
    try:
        return sha256_file(file) == shard["sha256"]
    except OSError:
        return False


def repair_store(root: str | Path) -> int:
    """Turn a damaged store back into one under construction: keep the shards ``progress.json`` records
    up to the first whose file is missing or differs from its sha256, delete the others, the manifest
    and the remembered checks; a writer reopened on it then resumes after the kept rows (their count
    is returned). Without a readable ``progress.json`` nothing says which rows are intact: that is a
    ``TokenStoreDamaged`` and nothing is deleted (``clear_store`` or ``tokens.rebuild`` starts over)."""
    root = Path(root)
    try:
        state = json.loads((root / PROGRESS).read_text())
        shards = list(state["shards"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise TokenStoreDamaged(
            f"{root}: cannot be repaired, {PROGRESS} is missing or unreadable ({type(e).__name__}), so which rows "
            "are intact is unknown: walt-cache --force encodes every scene again"
        ) from None
    kept, rows = [], 0
    for shard in shards:
        if shard["rows"][0] != rows or not _intact(root, shard):
            break
        kept.append(shard)
        rows = shard["rows"][1]
    for file in root.glob("tokens-*.npy"):
        if file.name not in {s["file"] for s in kept}:
            file.unlink()
    atomic_write_json(root / PROGRESS, state | {"shards": kept})
    for name in (MANIFEST, VERIFIED):
        (root / name).unlink(missing_ok=True)
    return rows


def write_token_store(
    root: str | Path, items: Iterable[tuple[Sequence[str], np.ndarray]], splits: Sequence[str], **writer_args
) -> Path:
    """Write ``(scene tokens, (B, M, d_w) array)`` batches into a store at ``root`` (no resume)."""
    writer = TokenStoreWriter(root, **writer_args)
    if writer.rows_done:
        raise TokenStoreError(f"{root}: already holds rows; use TokenStoreWriter to resume")
    for tokens, values in items:
        writer.append(tokens, values)
    return writer.close(splits)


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


__all__ = [
    "TokenStore",
    "TokenStoreError",
    "TokenStoreWriter",
    "pool_tokens",
    "store_size_bytes",
    "stored_tokens",
    "write_token_store",
]
