"""Bring your own world model: turn its tokens into a token store WALT reads.

Four ways in, all ending in :class:`walt.data.token_store.TokenStore`:

- ``walt-cache world_model=external world_model.encoder=module:function ...`` (stage ``tokens``)
  encodes every scene of every configured split with an importable callable: :func:`load_encoder`
  resolves it, :func:`encoder_inputs` is what it is given (no future: a world model sees the past);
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
import importlib
import io
import itertools
import os
import pickle
import sys
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from walt.data.navsim.pickle_io import RestrictedUnpickler, UnsafePickleError, plain_arrays
from walt.data.token_store import TokenStoreError
from walt.data.token_store_writer import TokenStoreWriter, write_token_store

__all__ = [
    "ENCODER_INPUTS",
    "PastProjection",
    "encode_to_store",
    "encoder_inputs",
    "import_navsim_cache",
    "load_encoder",
    "read_feature_file",
    "write_token_store",
]

# what an external encoder is given per batch of B scenes (everything known at the scene's present)
ENCODER_INPUTS = {
    "scene_token": "list[str] (B,): the scene's current-frame token (navsim's initial_token)",
    "log_name": "list[str] (B,): the log the scene was cut from",
    "current": "int64 tensor (B,): the current frame's index within the log (its history is the frames before)",
    "timestamp": "int64 tensor (B,): the current frame's time stamp, microseconds",
    "global_pose": "float64 tensor (B, 3): the current rear-axle pose (x, y, heading) in the map frame",
    "history": "float32 tensor (B, H, 3): the past poses in the current rear-axle frame (last row zero)",
    "ego_status": "float32 tensor (B, 8): velocity (2), acceleration (2), driving command one-hot (4)",
}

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


def load_encoder(spec: str, args: dict | None = None) -> Callable[[dict], Any]:
    """The callable ``spec`` = ``"package.module:name"`` names (the module importable, or a file in the
    current folder). With ``args`` (a mapping, possibly empty), ``name(**args)`` is called once and
    returns the encoder (a class taking a checkpoint path, say); without, ``name`` is the encoder."""
    from walt.utils.config import ConfigError

    module_name, sep, attr = str(spec).partition(":")
    if not sep or not module_name or not attr:
        raise ConfigError(f"world_model.encoder={spec!r}: expected 'package.module:function'")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name != module_name.split(".")[0] or os.getcwd() in sys.path:
            raise ConfigError(f"world_model.encoder={spec!r}: cannot import {module_name} ({err})") from None
        sys.path.insert(0, os.getcwd())  # a module beside the command, as `python -m` would find it
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as err2:
            raise ConfigError(f"world_model.encoder={spec!r}: cannot import {module_name} ({err2})") from None
    try:
        target = module
        for part in attr.split("."):
            target = getattr(target, part)
    except AttributeError:
        raise ConfigError(f"world_model.encoder={spec!r}: {module_name} has no {attr}") from None
    encoder = target(**dict(args)) if args is not None else target
    if not callable(encoder):
        raise ConfigError(f"world_model.encoder={spec!r}: {type(encoder).__name__} is not callable")
    return encoder


def encoder_inputs(dataset, rows: Sequence[int]) -> dict[str, Any]:
    """The batch an external encoder gets for ``rows`` of a ``SceneDataset`` (``ENCODER_INPUTS``)."""
    rows = np.asarray(rows, dtype=np.int64)
    a = dataset.index.arrays
    return {
        "scene_token": a["token"][rows].tolist(),
        "log_name": dataset.index.log_names[rows].tolist(),
        "current": torch.from_numpy(a["current"][rows].astype(np.int64)),
        "timestamp": torch.from_numpy(a["timestamp"][rows].astype(np.int64)),
        "global_pose": torch.from_numpy(a["global_pose"][rows].astype(np.float64)),
        "history": torch.from_numpy(a["history"][rows].astype(np.float32)),
        "ego_status": torch.from_numpy(a["ego_status"][rows].astype(np.float32)),
    }


class PastProjection:
    """A stand-in world model for trying the external path before plugging in your own: a fixed random
    projection (seeded) of the past poses and ego status to ``tokens`` x ``width`` tanh features. It
    knows nothing of the scene around the ego; use it to check commands and time walt's own steps
    (``world_model.encoder=walt.world_model.external:PastProjection world_model.encoder_args={...}``)."""

    def __init__(self, tokens: int = 64, width: int = 128, history: int = 4, seed: int = 0):
        self.tokens, self.width = int(tokens), int(width)
        inputs = 3 * int(history) + 8
        self.weight = np.random.default_rng(seed).standard_normal((inputs, self.tokens * self.width))
        self.weight /= np.sqrt(inputs)

    def __call__(self, batch: dict) -> np.ndarray:
        b = len(batch["scene_token"])
        x = np.concatenate([batch["history"].numpy().reshape(b, -1), batch["ego_status"].numpy()], axis=1)
        return np.tanh(x @ self.weight).astype(np.float32).reshape(b, self.tokens, self.width)


def as_token_array(values: Any, batch: int, where: str) -> np.ndarray:
    """An encoder's output as a float32 (B, M, d_w) array; anything else is an error naming ``where``."""
    if isinstance(values, torch.Tensor):
        values = values.detach().float().cpu().numpy()
    values = np.asarray(values, dtype=np.float32)
    if values.ndim != 3 or len(values) != batch:
        raise TokenStoreError(f"{where}: expected ({batch}, M, d_w) tokens, got an array of shape {values.shape}")
    return values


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
