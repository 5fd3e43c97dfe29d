"""Stage 2 results for the embedded default: open-loop errors of every planner variant.

    for e in raw ae jepa repa walt blind; do walt-train experiment=$e; done
    python experiments/stage2_report.py [overrides ...]

Reads each experiment's planner entry (same config as walt-train with those overrides): the val
split's open-loop errors of the sampled plans (one plan per scene, sample seed 0, N Euler steps),
training time and throughput, planning latency, and writes experiments/results/stage2.md.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from walt._conf import config_dir
from walt.stages.planner import planner_entry
from walt.tasks.planner import open_loop_errors
from walt.utils.machine import describe

EXPERIMENTS = ("raw", "ae", "jepa", "repa", "walt", "blind")
TIMES = 0.5 * np.arange(1, 9)  # the 8 waypoints, every 0.5 s


def constant_velocity_row(cfg) -> str:
    """A reference row: every scene drives on at its current body-frame velocity, heading kept."""
    dm = instantiate(cfg.data, token_store=None, token_store_hash=None)
    dm.setup()
    val = dm.dataset("val")
    ego, target = val.index.arrays["ego_status"], val.index.arrays["trajectory"]
    pred = np.zeros_like(target)
    pred[..., :2] = ego[:, None, 0:2] * TIMES[:, None]
    v = {k: float(x) for k, x in open_loop_errors(torch.from_numpy(pred), torch.from_numpy(target)).items()}
    return (
        f"| constant velocity | (no learning) | {v['ade']:.3f} | {v['fde']:.3f} | "
        + " | ".join(f"{v[f'l2_{s}s']:.3f}" for s in (1, 2, 3, 4))
        + " | | | | |"
    )


TARGET = {
    "raw": "raw waypoints",
    "ae": "AE latents",
    "jepa": "JEPA-Traj latents",
    "repa": "raw + REPA-Traj (0.1)",
    "walt": "WALT latents",
    "blind": "raw, tokens deranged",
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("overrides", nargs="*")
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "stage2.md"))
    args = parser.parse_args()
    rows, scenes, steps = [], 0, 0
    for experiment in EXPERIMENTS:
        with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
            cfg = compose("train", overrides=[f"experiment={experiment}", *args.overrides])
        entry = planner_entry(cfg.paths.store, cfg)
        if not entry.is_complete():
            print(f"{experiment}: no trained planner at {entry.path}; skipped")
            continue
        m = json.loads((entry.path / "metrics.json").read_text())
        v, scenes, steps = m["val"], m["val_scenes"], m["sampling_steps"]
        what = TARGET[experiment]
        rows.append(
            f"| {experiment} | {what} | {v['ade']:.3f} | {v['fde']:.3f} | "
            + " | ".join(f"{v[f'l2_{s}s']:.3f}" for s in (1, 2, 3, 4))
            + f" | {m['epochs']} | {m['train_seconds']:.0f} | {m['samples_per_second']:,.0f} | "
            f"{m['plan_ms_per_scene']:.2f} |"
        )
    rows.append(constant_velocity_row(cfg))
    overrides = " ".join(args.overrides)
    table = f"""# Stage 2 on the embedded default: open-loop errors of the planner variants

Commands: `for e in {" ".join(EXPERIMENTS)}; do walt-train experiment=$e {overrides}; done`, then
`python experiments/stage2_report.py {overrides}`. Machine: {describe()}.

Val split ({scenes:,} scenes), one sampled plan per scene (sample seed 0,
{steps} Euler steps), model seed 0; errors in metres, L2 at a horizon is the
displacement of the waypoint at that time. "plan ms" is the wall time of planning the val split in
batches of {cfg.planner.train.eval_batch_size}, per scene. Closed-loop PDMS / EPDMS is the
evaluation stage's job, not this table's.

| experiment | target | ADE | FDE | L2 1 s | L2 2 s | L2 3 s | L2 4 s | epochs | train s | samples/s | plan ms |
|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|
{chr(10).join(rows)}
"""
    Path(args.out).write_text(table)
    print(table)


if __name__ == "__main__":
    main()
