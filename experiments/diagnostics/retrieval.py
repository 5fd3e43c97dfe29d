"""Trajectory -> scene retrieval of trained WALT tokenizers over a whole split: is a trajectory's own
scene the best-aligned world-model teacher among all of the split's scenes (and among the scenes of
other logs only)? Uses each checkpoint's own projector and teacher (centred if it was trained so).

    python experiments/diagnostics/retrieval.py LABEL=<store>/tokenizer/<hash> [...] [--split val] [overrides ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from walt._conf import config_dir
from walt.models.alignment import AlignmentTerm, retrieval_accuracy
from walt.models.terms import find_term
from walt.stages.data import only_splits
from walt.tasks.base import load_task
from walt.tasks.tokenizer import trajectory_errors


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("entries", nargs="+", help="LABEL=TOKENIZER_ENTRY (a walt tokenizer's stage-store folder)")
    ap.add_argument("--split", default="val")
    ap.add_argument("--overrides", nargs="*", default=[], help="walt-train overrides naming the data")
    args = ap.parse_args()
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose("train", overrides=["experiment=walt", *args.overrides])
    dm = instantiate(cfg.data, splits=only_splits(cfg, args.split))
    dm.setup()
    data = dm.dataset(args.split)
    batch = data.__getitems__(list(range(len(data))))
    print("| tokenizer | ADE (m) | heading (deg) | top-1 | top-5 | top-1, other logs | top-5, other logs |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for item in args.entries:
        label, _, entry = item.partition("=")
        task = load_task(Path(entry) / "checkpoints" / "last.ckpt", map_location="cpu")
        align = find_term(task.objective, AlignmentTerm).alignment
        with torch.no_grad():
            z_sem, z_rec = task.tokenizer.encode(batch["trajectory"])
            err = trajectory_errors(task.tokenizer.decode(torch.cat([z_sem, z_rec], -1)), batch["trajectory"])
            acc = retrieval_accuracy(align.student(z_sem), align.teacher(batch["wm_tokens"]), batch["log_idx"])
        cells = [acc[k] * 100 for k in ("top1", "top5", "top1_other_logs", "top5_other_logs")]
        print(
            f"| {label} | {err['ade']:.3f} | {err['heading_deg']:.2f} | " + " | ".join(f"{c:.1f}" for c in cells) + " |"
        )
    print(f"\n{len(data)} {args.split} scenes (chance top-1 {100 / len(data):.2f}%).")


if __name__ == "__main__":
    main()
