"""How well a world model's tokens tell scenes apart, as L_WALT sees them.

L_WALT scores student i against teacher j by ``S_ij = u_i . h_j``, with ``h_j`` the mean of scene
j's L2-normalised tokens (``walt.models.alignment``). If every scene's ``h`` points the same way, a
positive's logit ``alpha S_ii`` barely exceeds a negative's and the loss has little to align with.
``discriminability`` measures that on a split's tokens: the mean and smallest pairwise cosine of the
``h``, the share of their energy that is scene-specific (varies between scenes), and the gap between
``S``'s diagonal and off-diagonal means, with the tokens as stored or centred per position
(``centre``: minus a per-position mean, e.g. the train split's, as ``align.centre_teacher`` does).
"""

from __future__ import annotations

import numpy as np

from walt.data.token_store import TokenStore


def scene_means(tokens: np.ndarray, centre: np.ndarray | None = None, eps: float = 1e-6) -> np.ndarray:
    """(N, M, d) tokens -> (N, d) float64: each scene's mean of L2-normalised tokens (minus ``centre``
    (M, d) first when given), the teacher vector of L_WALT."""
    x = np.asarray(tokens, dtype=np.float64)
    if centre is not None:
        x = x - np.asarray(centre, dtype=np.float64)
    norms = np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), eps)
    return (x / norms).mean(axis=1)


def discriminability(h: np.ndarray) -> dict[str, float]:
    """Statistics of the (N, d) teacher vectors of N >= 2 scenes (see the module docstring)."""
    h = np.asarray(h, dtype=np.float64)
    n = len(h)
    if n < 2:
        raise ValueError("discriminability needs at least two scenes")
    s = h @ h.T
    off = ~np.eye(n, dtype=bool)
    unit = h / np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-12)
    cos = unit @ unit.T
    energy = float((h**2).sum())
    specific = float(((h - h.mean(axis=0)) ** 2).sum())
    return {
        "scenes": n,
        "mean_pairwise_cosine": float(cos[off].mean()),
        "min_pairwise_cosine": float(cos[off].min()),
        "scene_specific_energy": specific / energy if energy > 0 else 0.0,
        "s_diagonal": float(s.diagonal().mean()),
        "s_off_diagonal": float(s[off].mean()),
    }


def split_tokens(store: TokenStore, split: str, limit: int | None = None) -> np.ndarray:
    """(N, M, d) tokens of the first ``limit`` scenes (all: ``None``) of ``split`` in a token store."""
    ranges = store.manifest.get("split_rows", {})
    if split not in ranges:
        raise KeyError(f"{store.root}: the token store has no split {split!r} (it has {', '.join(ranges)})")
    start, end = ranges[split]
    end = end if limit is None else min(end, start + int(limit))
    return np.asarray(store.read(np.arange(start, end)))


def position_mean(store: TokenStore, split: str, chunk: int = 4096) -> np.ndarray:
    """(M, d) float64: the per-position mean of all tokens of ``split`` (read in chunks)."""
    start, end = store.manifest["split_rows"][split]
    total = np.zeros(store.token_shape, dtype=np.float64)
    for a in range(start, end, chunk):
        total += np.asarray(store.read(np.arange(a, min(end, a + chunk))), dtype=np.float64).sum(axis=0)
    return total / max(1, end - start)


def store_discriminability(
    store: TokenStore, split: str = "val", centre_split: str = "train", limit: int | None = 1000
) -> dict[str, dict[str, float]]:
    """``{"stored": ..., "centred": ...}``: ``discriminability`` of ``split``'s teacher vectors as stored
    and centred per position by ``centre_split``'s mean (the train split, as Stage 1 centres them)."""
    tokens = split_tokens(store, split, limit)
    centre = position_mean(store, centre_split)
    return {
        "stored": discriminability(scene_means(tokens)),
        "centred": discriminability(scene_means(tokens, centre)),
    }
