"""Trajectory-representation analysis (the paper's Fig. 4): how well each representation separates
the behaviour classes.

Each representation (raw waypoints, a tokenizer's z_sem, ...) of the same samples is flattened and
l2-normalised; cosine similarities within a class (self-pairs excluded) and between classes, the
class-pair mean-similarity matrix, and a t-SNE embedding with cosine distance (scikit-learn).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def normalized(x: np.ndarray) -> np.ndarray:
    """(N, ...) -> (N, D) rows of unit l2 norm (a zero row stays zero)."""
    flat = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    norm = np.linalg.norm(flat, axis=1, keepdims=True)
    return flat / np.where(norm > 0, norm, 1.0)


@dataclass
class SimilarityStats:
    classes: tuple[str, ...]
    within: np.ndarray  # cosine similarities of distinct same-class pairs (each unordered pair once)
    between: np.ndarray  # cosine similarities of different-class pairs (each unordered pair once)
    class_means: np.ndarray  # (C, C): mean similarity of class a's to class b's members (diagonal: no self-pairs)
    counts: np.ndarray  # (C,) samples per class

    @property
    def within_mean(self) -> float:
        return float(self.within.mean()) if len(self.within) else float("nan")

    @property
    def between_mean(self) -> float:
        return float(self.between.mean()) if len(self.between) else float("nan")

    @property
    def separation(self) -> float:
        """within - between mean similarity: larger means classes are more distinct."""
        return self.within_mean - self.between_mean

    def summary(self) -> dict:
        return {
            "within_mean": self.within_mean,
            "between_mean": self.between_mean,
            "separation": self.separation,
            "counts": dict(zip(self.classes, self.counts.tolist(), strict=True)),
            "class_means": self.class_means.tolist(),
        }


def similarity_stats(x: np.ndarray, labels: np.ndarray, classes: tuple[str, ...]) -> SimilarityStats:
    """Cosine-similarity statistics of samples ``x`` (N, ...) with integer ``labels`` (N,) indexing
    ``classes``; samples with a label outside ``range(len(classes))`` (e.g. ``other`` = -1) are left out."""
    labels = np.asarray(labels)
    keep = (labels >= 0) & (labels < len(classes))
    v, y = normalized(np.asarray(x)[keep]), labels[keep]
    sim = v @ v.T
    iu = np.triu_indices(len(v), k=1)
    same = y[iu[0]] == y[iu[1]]
    pairs = sim[iu]
    c = len(classes)
    means = np.full((c, c), np.nan)
    for a in range(c):
        ia = np.flatnonzero(y == a)
        for b in range(c):
            ib = np.flatnonzero(y == b)
            block = sim[np.ix_(ia, ib)]
            if a == b:
                n = len(ia)
                if n > 1:
                    means[a, b] = (block.sum() - np.trace(block)) / (n * (n - 1))
            elif len(ia) and len(ib):
                means[a, b] = block.mean()
    return SimilarityStats(classes, pairs[same], pairs[~same], means, np.bincount(y, minlength=c))


def tsne(x: np.ndarray, seed: int = 0) -> np.ndarray:
    """2-D t-SNE of the normalised rows with cosine distance."""
    from sklearn.manifold import TSNE

    v = normalized(x)
    perplexity = float(min(30, max(2, (len(v) - 1) // 3)))
    return TSNE(2, metric="cosine", perplexity=perplexity, init="random", random_state=seed).fit_transform(v)


def figure(representations: dict[str, tuple[np.ndarray, np.ndarray]], classes: tuple[str, ...], seed: int = 0):
    """One column per representation: similarity histograms, class-pair heatmap, t-SNE."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(representations)
    fig, axes = plt.subplots(3, len(names), figsize=(4.2 * len(names), 11), squeeze=False)
    colors = plt.get_cmap("tab10")
    stats = {}
    for j, name in enumerate(names):
        x, labels = representations[name]
        s = similarity_stats(x, labels, classes)
        stats[name] = s
        ax = axes[0, j]
        bins = np.linspace(-1, 1, 41)
        ax.hist(s.between, bins=bins, density=True, alpha=0.6, label=f"between ({s.between_mean:.2f})")
        ax.hist(s.within, bins=bins, density=True, alpha=0.6, label=f"within ({s.within_mean:.2f})")
        ax.set_title(name)
        ax.set_xlabel("cosine similarity")
        ax.legend(fontsize=8)
        ax = axes[1, j]
        im = ax.imshow(s.class_means, vmin=-1, vmax=1, cmap="coolwarm")
        ax.set_xticks(range(len(classes)), [c.replace("_", "\n") for c in classes], fontsize=6)
        ax.set_yticks(range(len(classes)), [c.replace("_", " ") for c in classes], fontsize=6)
        for a in range(len(classes)):
            for b in range(len(classes)):
                if np.isfinite(s.class_means[a, b]):
                    ax.text(b, a, f"{s.class_means[a, b]:.2f}", ha="center", va="center", fontsize=6)
        fig.colorbar(im, ax=ax, fraction=0.046)
        ax = axes[2, j]
        keep = (labels >= 0) & (labels < len(classes))
        emb = tsne(np.asarray(x)[keep], seed)
        for k, cls in enumerate(classes):
            sel = labels[keep] == k
            ax.scatter(emb[sel, 0], emb[sel, 1], s=4, color=colors(k), label=cls)
        ax.set_xticks([])
        ax.set_yticks([])
        if j == 0:
            ax.legend(fontsize=6, markerscale=3)
    fig.tight_layout()
    return fig, stats
