"""Where a sample's world-model tokens come from: the interface the token store implements."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class TokenSource(Protocol):
    """Maps scene tokens to rows and reads (B, M, d_w) token arrays for rows."""

    token_shape: tuple[int, int]  # (M, d_w)

    def rows(self, tokens: Sequence[str]) -> np.ndarray:
        """(B,) int64 rows of ``tokens``; raises ``KeyError`` naming the first missing scene token."""
        ...

    def read(self, rows: np.ndarray) -> np.ndarray:
        """(B, M, d_w) tokens of ``rows``."""
        ...


class ArrayTokenSource:
    """Tokens held in memory, e.g. from a world model run in the same process."""

    def __init__(self, tokens: Sequence[str], array: np.ndarray):
        array = np.asarray(array)
        if array.ndim != 3 or len(array) != len(tokens):
            raise ValueError(f"expected an array (len(tokens)={len(tokens)}, M, d_w), got {array.shape}")
        self._row = {str(t): i for i, t in enumerate(tokens)}
        if len(self._row) != len(tokens):
            raise ValueError("duplicate scene tokens")
        self.array = array
        self.token_shape = tuple(array.shape[1:])

    def rows(self, tokens: Sequence[str]) -> np.ndarray:
        try:
            return np.array([self._row[str(t)] for t in tokens], dtype=np.int64)
        except KeyError as e:
            raise KeyError(f"scene {e.args[0]}: no world-model tokens for it") from None

    def read(self, rows: np.ndarray) -> np.ndarray:
        return self.array[rows]
