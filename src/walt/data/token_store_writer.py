"""Writing a token store (the format and the reader: ``walt.data.token_store``).

Writers append rows shard by shard; each shard is written atomically and recorded in
``progress.json`` with its sha256 and scene tokens, so an interrupted write resumes after the
last complete shard without duplicate or missing rows. The manifest is written last. A damaged
store goes back under construction with ``repair_store`` (its intact shards before the first
damaged one kept), or is cleared with ``clear_store``.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from walt.data.token_store import (
    FORMAT,
    MANIFEST,
    PROGRESS,
    SHARD_BYTES,
    VERIFIED,
    VERSION,
    TokenStoreDamaged,
    TokenStoreError,
    _pooled_grid,
    pool_tokens,
    row_map_digest,
    sha256_file,
)
from walt.utils.io import atomic_open, atomic_write_json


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


__all__ = ["TokenStoreWriter", "clear_store", "repair_store", "stored_tokens", "write_token_store"]
