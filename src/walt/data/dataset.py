"""The scene dataset: samples read from the scene index arrays, whole batches at a time."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from walt.data.index import SceneIndex
from walt.data.tokens import TokenSource
from walt.utils.keyed_random import keyed_permutation

TENSOR_FIELDS = {  # index field -> dtype in the sample
    "trajectory": torch.float32,
    "future": torch.float32,
    "history": torch.float32,
    "ego_status": torch.float32,
    "behavior": torch.int64,
    "braking": torch.bool,
    "curve": torch.bool,
}


def derangement(n: int, seed: int, *keys: int | str) -> np.ndarray:
    """A keyed permutation of ``range(n)`` without fixed points (n >= 2): one cycle through a shuffled order."""
    if n < 2:
        raise ValueError(f"cannot shuffle the world-model tokens of a split with {n} scene(s)")
    order = keyed_permutation(seed, n, "token_shuffle", *keys)
    out = np.empty(n, dtype=np.int64)
    out[order] = np.roll(order, -1)  # scene order[i] reads the tokens of scene order[i + 1]
    return out


def token_rows(source: TokenSource, tokens: np.ndarray, split: str) -> np.ndarray:
    """The token-source rows of a split's scenes; every scene must have tokens, or a ``TokenStoreError``
    says how many do not, names the first few and the store (when the data module is set up, before
    any training step)."""
    try:
        return source.rows(tokens)
    except KeyError:
        from walt.data.token_store import TokenStoreError

        missing = []
        for t in tokens.tolist():
            try:
                source.rows([t])
            except KeyError:
                missing.append(t)
        where = getattr(source, "root", "the token source")
        raise TokenStoreError(
            f"{where}: {len(missing)} of the {len(tokens)} {split} scenes have no world-model tokens "
            f"(e.g. {', '.join(missing[:3])}); encode every scene of every split into the store"
        ) from None


class SceneDataset(Dataset):
    """Samples of one split (the sample dict of the design's data contract).

    ``__getitems__`` serves a whole batch with one fancy-index per array, so the DataLoader never
    builds per-sample dicts; ``__getitem__`` is the same path for a single row.
    """

    def __init__(
        self,
        index: SceneIndex,
        split: str,
        token_source: TokenSource | None = None,
        token_shuffle_seed: int | None = None,
    ):
        self.index = index
        self.split = split
        self.token_source = token_source
        self._log_names = index.log_names
        self._token_rows = token_rows(token_source, index.tokens, split) if token_source is not None else None
        if token_shuffle_seed is not None and self._token_rows is not None:
            # the blind control: every scene gets the world-model tokens of another scene of the split
            self._token_rows = self._token_rows[derangement(len(self), token_shuffle_seed, split)]

    def __len__(self) -> int:
        return len(self.index)

    def __getitems__(self, indices: Sequence[int]) -> dict[str, Any]:
        rows = np.asarray(indices, dtype=np.int64)
        a = self.index.arrays
        batch: dict[str, Any] = {
            "scene_token": a["token"][rows].tolist(),
            "log_name": self._log_names[rows].tolist(),
            "scene_idx": torch.from_numpy(rows.copy()),
            "log_idx": torch.from_numpy(a["log"][rows].astype(np.int64)),  # for same-log exclusions
        }
        for key, dtype in TENSOR_FIELDS.items():
            batch[key] = torch.from_numpy(a[key][rows]).to(dtype)
        if self._token_rows is not None:
            batch["wm_tokens"] = torch.from_numpy(np.ascontiguousarray(self.token_source.read(self._token_rows[rows])))
        return batch

    def token_mean(self, chunk: int = 4096) -> np.ndarray:
        """(M, d_w) float64: the per-position mean of the world-model tokens of this split's scenes."""
        if self._token_rows is None:
            raise ValueError(f"split '{self.split}' has no world-model tokens")
        total = np.zeros(self.token_source.token_shape, dtype=np.float64)
        for start in range(0, len(self), chunk):
            rows = self._token_rows[start : start + chunk]
            total += self.token_source.read(np.sort(rows)).astype(np.float64).sum(axis=0)
        return total / max(1, len(self))

    def __getitem__(self, i: int) -> dict[str, Any]:
        if not -len(self) <= i < len(self):
            raise IndexError(f"scene {i} out of range for split '{self.split}' with {len(self)} scenes")
        batch = self.__getitems__([i % len(self)])
        return {k: v[0] for k, v in batch.items()}


def collate_scenes(batch: dict[str, Any] | list[dict[str, Any]]) -> dict[str, Any]:
    """Collate for scene samples: a batch from ``__getitems__`` passes through, a list is stacked."""
    if isinstance(batch, dict):
        return batch
    out: dict[str, Any] = {}
    for key in batch[0]:
        values = [sample[key] for sample in batch]
        out[key] = torch.stack(values) if isinstance(values[0], torch.Tensor) else list(values)
    return out
