"""Keyed randomness: draws that depend only on (seed, stream, epoch, sample index).

Training randomness that belongs to a *sample* (semantic masks, JEPA offsets, flow noise and
times) is drawn from a counter-based generator instead of a stateful one. A sample's draw is then
the same whichever rank, batch or worker handles it, so a 2-rank run reproduces a 1-rank run and a
resumed run continues exactly.

The generator is SplitMix64 (Steele, Lea & Flood, "Fast splittable pseudorandom number
generators", OOPSLA 2014) applied to a hash chain of the keys, in well-defined unsigned 64-bit
numpy arithmetic, so the numbers do not depend on the torch version or the device.
"""

from __future__ import annotations

import hashlib

import numpy as np
import torch

_MASK = (1 << 64) - 1
_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = (np.uint64(s) for s in (30, 27, 31, 11))


def splitmix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64 output function of state ``x`` (uint64 array, wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        z = np.asarray(x, dtype=np.uint64) + _GAMMA
        z = (z ^ (z >> _S30)) * _M1
        z = (z ^ (z >> _S27)) * _M2
        return z ^ (z >> _S31)


def _as_u64(key: int | str) -> int:
    if isinstance(key, str):
        return int.from_bytes(hashlib.blake2b(key.encode("utf-8"), digest_size=8).digest(), "little")
    return int(key) & _MASK


def key_hash(*keys: int | str) -> int:
    """Fold any number of int/str keys into one 64-bit value (order matters)."""
    h = np.zeros(1, dtype=np.uint64)
    for key in keys:
        h = splitmix64(h ^ np.uint64(_as_u64(key)))
    return int(h[0])


def keyed_seed(seed: int, *keys: int | str) -> int:
    """A 63-bit seed for ``torch.Generator.manual_seed`` / numpy derived from ``seed`` and keys."""
    return key_hash(seed, *keys) >> 1


def keyed_generator(seed: int, *keys: int | str, device: str | torch.device = "cpu") -> torch.Generator:
    """A fresh ``torch.Generator`` seeded by ``keyed_seed(seed, *keys)``, for draws not tied to samples."""
    g = torch.Generator(device=device)
    g.manual_seed(keyed_seed(seed, *keys))
    return g


def keyed_permutation(seed: int, n: int, *keys: int | str) -> np.ndarray:
    """A permutation of ``range(n)`` that depends only on ``seed`` and the keys (int64)."""
    draws = KeyedRandom(seed, "permutation").bits(key_hash(*keys), np.arange(n), 1)[:, 0]
    return np.argsort(draws, kind="stable").astype(np.int64)


class KeyedRandom:
    """Per-sample draws keyed by ``(seed, stream, epoch, sample index)``.

    ``stream`` names what the numbers are for (``"sem_mask"``, ``"flow_noise"`` ...), so that two
    uses never share numbers. Every method takes ``index`` (B,) of global sample indices (e.g. the
    batch's ``scene_idx``) and returns a tensor (B, *shape) on ``index``'s device.
    """

    def __init__(self, seed: int, stream: str):
        self.seed = int(seed)
        self.stream = stream
        self._base = key_hash(self.seed, stream)

    def bits(self, epoch: int, index: np.ndarray | torch.Tensor, n: int) -> np.ndarray:
        """(B, n) uint64: ``n`` independent 64-bit words per sample."""
        if isinstance(index, torch.Tensor):
            index = index.detach().cpu().numpy()
        idx = np.asarray(index).astype(np.int64).astype(np.uint64).reshape(-1)
        base = np.uint64(key_hash(self._base, epoch))
        per_sample = splitmix64(splitmix64(idx) ^ base)  # (B,)
        counters = splitmix64(np.arange(1, n + 1, dtype=np.uint64))  # (n,)
        return splitmix64(per_sample[:, None] ^ counters[None, :])  # (B, n)

    def _uniform64(self, epoch: int, index, numel: int) -> np.ndarray:
        top53 = (self.bits(epoch, index, numel) >> _S11).astype(np.float64)
        return (top53 + 0.5) * (2.0**-53)  # strictly inside (0, 1)

    def uniform(self, epoch: int, index, shape: tuple[int, ...] = (), dtype=torch.float32) -> torch.Tensor:
        numel = int(np.prod(shape, dtype=np.int64))
        u = self._uniform64(epoch, index, numel).reshape(-1, *shape)
        return torch.from_numpy(u).to(device=_device(index), dtype=dtype)

    def normal(self, epoch: int, index, shape: tuple[int, ...] = (), dtype=torch.float32) -> torch.Tensor:
        numel = int(np.prod(shape, dtype=np.int64))
        u = self._uniform64(epoch, index, 2 * numel)
        u1, u2 = u[:, :numel], u[:, numel:]
        z = np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)  # Box-Muller
        return torch.from_numpy(z.reshape(-1, *shape)).to(device=_device(index), dtype=dtype)

    def bernoulli(self, p: float, epoch: int, index, shape: tuple[int, ...] = ()) -> torch.Tensor:
        return self.uniform(epoch, index, shape, dtype=torch.float64) < p


def _device(index) -> torch.device:
    return index.device if isinstance(index, torch.Tensor) else torch.device("cpu")
