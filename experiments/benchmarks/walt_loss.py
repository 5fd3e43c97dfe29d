"""Step time of L_WALT: the fast similarity (means of normalised tokens) vs. the naive mean over token pairs.

    python experiments/benchmarks/walt_loss.py [--sizes 64 256 1024] [--repeats 5]

K = 2 student tokens (projected to d_w), M = 64 teacher tokens, d_w = 128; forward + backward of the
symmetric cross-entropy on one process. The naive path computes every K x M token-pair cosine
(``(N K) x (N M)`` logits, O(N^2 K M d)); the fast one S = u h^T (O(N^2 d)). Both give the same loss.
Writes experiments/results/walt_loss.md.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
import torch.nn.functional as F

from walt.models.alignment import token_pair_similarity
from walt.utils.machine import describe


def naive_similarity(student: torch.Tensor, teacher: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    n, k, d = student.shape
    m = teacher.shape[1]
    u = F.normalize(student, dim=-1, eps=eps).reshape(n * k, d)
    h = F.normalize(teacher, dim=-1, eps=eps).reshape(-1, d)
    return (u @ h.T).reshape(n, k, -1, m).mean(dim=(1, 3))  # (N, N') mean over all pairs


def step(similarity, student, teacher, scale=14.3):
    s = scale * similarity(student, teacher)
    labels = torch.arange(len(s))
    loss = 0.5 * (F.cross_entropy(s, labels) + F.cross_entropy(s.T, labels))
    loss.backward()
    return loss.detach()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 256, 1024])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "results" / "walt_loss.md"))
    args = parser.parse_args()
    rows = []
    for n in args.sizes:
        g = torch.Generator().manual_seed(0)
        student = torch.randn(n, 2, 128, generator=g, requires_grad=True)
        teacher = torch.randn(n, 64, 128, generator=g)
        assert torch.allclose(
            step(token_pair_similarity, student, teacher), step(naive_similarity, student, teacher), atol=1e-4
        )
        times = {}
        for name, fn in (("fast", token_pair_similarity), ("naive", naive_similarity)):
            runs = []
            for _ in range(args.repeats):
                start = time.perf_counter()
                step(fn, student, teacher)
                runs.append(1000 * (time.perf_counter() - start))
            times[name] = statistics.median(runs)
        rows.append(f"| {n} | {times['fast']:.2f} | {times['naive']:.1f} | {times['naive'] / times['fast']:.0f}x |")
    table = f"""# L_WALT step time: fast vs. naive similarity

Command: `python experiments/benchmarks/walt_loss.py --sizes {" ".join(map(str, args.sizes))} --repeats {args.repeats}`

Machine: {describe()}; torch {torch.__version__}, {torch.get_num_threads()} threads. K = 2, M = 64, d_w = 128, float32,
forward + backward of the symmetric cross-entropy; medians of {args.repeats} runs (ms).

| global batch N | fast (ms) | naive (ms) | speed-up |
|---:|---:|---:|---:|
{chr(10).join(rows)}
"""
    Path(args.out).write_text(table)
    print(table)


if __name__ == "__main__":
    main()
