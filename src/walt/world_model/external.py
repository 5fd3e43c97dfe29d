"""Bring your own world model: turn its tokens into a token store WALT reads.

Three ways in, all ending in :class:`walt.data.token_store.TokenStore`:

- :func:`write_token_store` (re-exported) takes ``(scene tokens, (B, M, d_w) array)`` batches
  from anywhere, e.g. a loop over your own dataloader;
- :func:`encode_to_store` runs an encoder (any ``nn.Module`` or callable) over the batches of a
  ``WaltDataModule`` split (or any iterable of sample dicts with a ``token`` list);
- :func:`import_navsim_cache` copies tensors out of a NAVSIM-style feature cache
  (``<root>/<log>/<token>/<name>.gz``, gzip-pickled ``{str: torch.Tensor}``), read with an
  unpickler that admits only torch's tensor-rebuild functions and numpy.
"""

from __future__ import annotations

import gzip
import io
import itertools
import pickle
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from walt.data.navsim.pickle_io import RestrictedUnpickler, UnsafePickleError, plain_arrays
from walt.data.token_store import TokenStoreError, TokenStoreWriter, write_token_store

__all__ = ["encode_to_store", "import_navsim_cache", "read_feature_file", "write_token_store"]

_TORCH_DTYPES = {name for name in dir(torch) if isinstance(getattr(torch, name, None), torch.dtype)}


def _storage_from_bytes(data: bytes):
    """Replacement for ``torch.storage._load_from_bytes``: the inner payload is loaded weights-only."""
    return torch.load(io.BytesIO(data), weights_only=True)


class TorchRestrictedUnpickler(RestrictedUnpickler):
    """The log unpickler plus torch's tensor rebuilding (as ``torch.load(weights_only=True)`` allows)."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in (("torch._utils", "_rebuild_tensor_v2"), ("torch._utils", "_rebuild_parameter")):
            return getattr(torch._utils, name)
        if (module, name) == ("torch.storage", "_load_from_bytes"):
            return _storage_from_bytes
        if (module, name) == ("collections", "OrderedDict"):
            from collections import OrderedDict

            return OrderedDict
        if module == "torch" and name in _TORCH_DTYPES:
            return getattr(torch, name)
        return super().find_class(module, name)


def read_feature_file(path: str | Path) -> dict[str, torch.Tensor]:
    """One NAVSIM cache file (gzip + pickle of ``{str: Tensor}``), safely."""
    path = Path(path)
    try:
        with gzip.open(path, "rb") as f:
            obj = plain_arrays(TorchRestrictedUnpickler(f).load())
    except UnsafePickleError as e:
        raise TokenStoreError(f"{path}: unsafe pickle: {e}") from None
    except (OSError, EOFError, pickle.UnpicklingError, ValueError, RuntimeError) as e:
        raise TokenStoreError(f"{path}: unreadable feature cache file ({type(e).__name__}: {e})") from None
    if not isinstance(obj, dict):
        raise TokenStoreError(f"{path}: holds a {type(obj).__name__}, expected a dict of tensors")
    return obj


def import_navsim_cache(
    cache_root: str | Path,
    out: str | Path,
    *,
    feature: str,
    key: str,
    tokens: Sequence[str] | None = None,
    name: str,
    config_hash: str,
    grid: Sequence[int] | None = None,
    pool: str | None = None,
    shard_rows: int | None = None,
    splits: Sequence[str] = ("all",),
    progress: bool = True,
) -> Path:
    """Build a token store from ``<cache_root>/<log>/<token>/<feature>.gz`` files, tensor ``key`` each.

    ``tokens`` restricts (and orders) the scenes; by default every cached scene, sorted by log and token.
    Each tensor must be (M, d_w) (or (d_w,), stored as M = 1).
    """
    cache_root = Path(cache_root)
    files = {p.parent.name: p for p in sorted(cache_root.glob(f"*/*/{feature}.gz"))}
    if not files:
        raise TokenStoreError(f"{cache_root}: no <log>/<token>/{feature}.gz files")
    order = list(tokens) if tokens is not None else list(files)
    missing = [t for t in order if t not in files]
    if missing:
        raise TokenStoreError(f"scene {missing[0]}: no {feature}.gz under {cache_root} ({len(missing)} missing)")

    def rows():
        for token in tqdm(order, desc=f"importing {feature}", unit="scene", disable=not progress):
            tensors = read_feature_file(files[token])
            if key not in tensors:
                raise TokenStoreError(f"{files[token]}: scene {token}: no tensor '{key}' (has {sorted(tensors)})")
            value = torch.as_tensor(tensors[key]).float().numpy()
            yield [token], value.reshape(1, -1, value.shape[-1])

    batches = rows()
    first = next(batches)
    return write_token_store(
        out,
        itertools.chain([first], batches),
        splits,
        name=name,
        config_hash=config_hash,
        token_shape=first[1].shape[1:],
        grid=grid,
        pool=pool,
        shard_rows=shard_rows,
    )


def encode_to_store(
    encoder: Callable[[dict], Any],
    batches: Iterable[dict],
    out: str | Path,
    *,
    name: str,
    config_hash: str,
    splits: Sequence[str] = ("all",),
    grid: Sequence[int] | None = None,
    pool: str | None = None,
    shard_rows: int | None = None,
) -> Path:
    """Run ``encoder(batch) -> (B, M, d_w)`` over ``batches`` (each with ``batch["scene_token"]``) into a store."""
    writer = None
    with torch.inference_mode():
        for batch in batches:
            values = encoder(batch)
            values = values.detach().float().cpu().numpy() if isinstance(values, torch.Tensor) else np.asarray(values)
            if writer is None:
                writer = TokenStoreWriter(
                    out,
                    name=name,
                    config_hash=config_hash,
                    token_shape=values.shape[1:],
                    grid=grid,
                    pool=pool,
                    shard_rows=shard_rows,
                )
                if writer.rows_done:
                    raise TokenStoreError(f"{out}: already holds rows")
            writer.append(list(batch["scene_token"]), values)
    if writer is None:
        raise TokenStoreError("no batches to encode")
    return writer.close(splits)
