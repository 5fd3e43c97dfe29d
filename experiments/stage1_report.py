"""Stage 1 results for the embedded default: reconstruction and retrieval of ae, walt and jepa.

    for e in ae walt jepa; do walt-train experiment=$e stage=tokenizer; done
    python experiments/stage1_report.py [overrides ...]

Reads each experiment's tokenizer entry (same config as walt-train with those overrides), scores
it on the val split (ADE/FDE/heading of the reconstruction with z_sem kept and with z_sem masked,
and for walt the trajectory -> scene retrieval over the whole val split), and writes
experiments/results/stage1.md.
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
from walt.models.tokenizer import load_tokenizer
from walt.stages.tokenizer import tokenizer_entry
from walt.tasks.base import load_task
from walt.tasks.tokenizer import trajectory_errors
from walt.utils.machine import describe


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("overrides", nargs="*")
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "stage1.md"))
    args = parser.parse_args()
    rows, retrieval = [], []
    for experiment in ("ae", "walt", "jepa"):
        with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
            cfg = compose("train", overrides=[f"experiment={experiment}", *args.overrides])
        entry = tokenizer_entry(cfg.paths.store, cfg)
        if not entry.is_complete():
            print(f"{experiment}: no trained tokenizer at {entry.path}; skipped")
            continue
        metrics = entry.metrics()
        tok = load_tokenizer(entry.export)
        dm = instantiate(cfg.data, **({} if experiment == "walt" else {"token_store": None, "token_store_hash": None}))
        dm.setup()
        val = dm.datasets["val"]
        batch = val.__getitems__(list(range(len(val))))
        with torch.no_grad():
            z_sem, z_rec = tok.encode(batch["trajectory"])
            full = trajectory_errors(tok.decode(torch.cat([z_sem, z_rec], -1)), batch["trajectory"])
            masked = trajectory_errors(tok.decode(torch.cat([0 * z_sem, z_rec], -1)), batch["trajectory"])
        rows.append(
            f"| {experiment} | {full['ade']:.3f} | {full['fde']:.3f} | {full['heading_deg']:.2f} | "
            f"{masked['ade']:.3f} | {masked['fde']:.3f} | {metrics['epochs']} | "
            f"{metrics['train_seconds']:.0f} | {metrics['samples_per_second']:,.0f} |"
        )
        if experiment == "walt":
            task = load_task(entry.checkpoint, map_location="cpu")
            align = find_term(task.objective, AlignmentTerm).alignment
            with torch.no_grad():
                u = align.student(task.tokenizer.encode(batch["trajectory"])[0])
                h = align.teacher(batch["wm_tokens"])
            acc = retrieval_accuracy(u, h, batch["log_idx"])
            chance = 1.0 / len(val)
            retrieval.append(
                f"| whole val split ({len(val):,} scenes; chance top-1 {100 * chance:.2f}%) | "
                f"{100 * acc['top1']:.1f} | {100 * acc['top5']:.1f} | {100 * acc['top1_other_logs']:.1f} | "
                f"{100 * acc['top5_other_logs']:.1f} |"
            )
            m = metrics["metrics"]
            retrieval.append(
                f"| training batches (global batch {cfg.tokenizer.train.batch_size}), last epoch | "
                f"{100 * m['train/retrieval_top1']:.1f} | {100 * m['train/retrieval_top5']:.1f} | "
                f"{100 * m['train/retrieval_top1_other_logs']:.1f} | "
                f"{100 * m['train/retrieval_top5_other_logs']:.1f} |"
            )
            retrieval.append(f"\nalpha = {m['train/alpha']:.1f} at the end of training.")
    overrides = " ".join(args.overrides)
    table = f"""# Stage 1 on the embedded default: the dual-branch tokenizer for ae, walt, jepa

Commands: `for e in ae walt jepa; do walt-train experiment=$e stage=tokenizer {overrides}; done`, then
`python experiments/stage1_report.py {overrides}`. Machine: {describe()}.

Reconstruction of the val split's 4 s targets (metres, degrees); "z_sem masked" decodes from z_rec
alone, as the decoder sees half the training samples.

| experiment | ADE | FDE | heading | ADE, z_sem masked | FDE, z_sem masked | epochs | train s | samples/s |
|---|---:|---:|---:|---:|---:|---:|---:|---:|
{chr(10).join(rows)}

WALT trajectory -> scene retrieval (is a trajectory's own scene the best-aligned world-model
teacher?), in %; "other logs" leaves out the other scenes of the same log, which look alike.

| candidates | top-1 | top-5 | top-1, other logs | top-5, other logs |
|---|---:|---:|---:|---:|
{chr(10).join(retrieval)}
"""
    Path(args.out).write_text(table)
    print(table)


if __name__ == "__main__":
    main()
