"""How well a token store's world-model tokens tell scenes apart, as stored and centred per position
(``walt.analysis.teacher``): the teacher L_WALT aligns with.

    python experiments/diagnostics/teacher_discriminability.py --store <store>/tokens/<hash> \
        [--split val] [--centre-split train] [--scenes 1000] [--out experiments/results/teacher_discriminability.md]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from walt.analysis.teacher import store_discriminability
from walt.data.token_store import TokenStore
from walt.utils.machine import describe

ROWS = (
    ("mean_pairwise_cosine", "mean pairwise cosine of h"),
    ("min_pairwise_cosine", "smallest pairwise cosine of h"),
    ("scene_specific_energy", "scene-specific share of h's energy"),
    ("s_diagonal", "S_ii, mean (positives)"),
    ("s_off_diagonal", "S_ij, mean (negatives)"),
)


def table(result: dict, alphas=(19.5, 100.0)) -> str:
    lines = ["| statistic | stored | centred |", "|---|---|---|"]
    for key, label in ROWS:
        lines.append(f"| {label} | {result['stored'][key]:.4f} | {result['centred'][key]:.4f} |")
    for alpha in alphas:
        gaps = [alpha * (result[k]["s_diagonal"] - result[k]["s_off_diagonal"]) for k in ("stored", "centred")]
        lines.append(f"| logit gap alpha (S_ii - S_ij) at alpha = {alpha:g} | {gaps[0]:.2f} | {gaps[1]:.2f} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", type=Path, required=True, help="a token store directory")
    ap.add_argument("--split", default="val")
    ap.add_argument("--centre-split", default="train", help="whose per-position mean centres the tokens")
    ap.add_argument("--scenes", type=int, default=1000, help="the first N scenes of --split (0: all)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    store = TokenStore(args.store)
    result = store_discriminability(store, args.split, args.centre_split, args.scenes or None)
    n = result["stored"]["scenes"]
    text = (
        f"# Teacher discriminability\n\n"
        f"The world-model tokens of {n} {args.split} scenes (token store `{store.root.name}`, world model "
        f"`{store.config_hash}`, tokens {tuple(store.token_shape)}); h is a scene's mean of L2-normalised "
        f"tokens, S_ij = h_i . h_j as in L_WALT; centred: minus the {args.centre_split} split's per-position "
        f"mean first (`tokenizer.terms.align.centre_teacher=true`).\n\n{table(result)}\n\n"
        f"Command: `python {' '.join(sys.argv)}`. Machine: {describe()}.\n"
    )
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
