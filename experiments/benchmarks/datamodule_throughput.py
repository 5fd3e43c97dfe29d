"""Samples/s of the DataModule from the scene index vs. re-reading log pickles for every item.

    python experiments/benchmarks/datamodule_throughput.py [--logs 40] [--frames 100] [--repeats 5]

Writes experiments/results/datamodule_throughput.md. Both paths run in one process, one after
the other, repeated; the table reports medians and their ratio.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from walt.data import WaltDataModule
from walt.data.navsim import cut_log, parse_frames, read_log, write_log
from walt.data.navsim.frames import toy_drive_frames
from walt.utils.machine import cpu_name


class PickleDataset(Dataset):
    """The naive path: every item opens its log pickle and cuts its one scene."""

    def __init__(self, index):
        self.paths = [index.logs[i].path for i in index.arrays["log"]]
        self.tokens = index.tokens.tolist()

    def __len__(self):
        return len(self.tokens)

    def __getitem__(self, i):
        cut = cut_log(parse_frames(read_log(self.paths[i]), self.paths[i]), frame_interval=1, tokens={self.tokens[i]})
        return {
            "trajectory": torch.from_numpy(cut.trajectory[0]).float(),
            "future": torch.from_numpy(cut.future[0]).float(),
            "history": torch.from_numpy(cut.history[0]).float(),
            "ego_status": torch.from_numpy(cut.ego_status[0]).float(),
            "scene_idx": torch.tensor(i),
        }


def samples_per_second(loader, max_samples):
    n = 0
    start = time.perf_counter()
    for batch in loader:
        n += len(batch["scene_idx"])
        if n >= max_samples:
            break
    return n / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=40)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--pickle-samples", type=int, default=640)
    default_out = Path(__file__).resolve().parents[1] / "results" / "datamodule_throughput.md"
    parser.add_argument("--out", default=str(default_out))
    args = parser.parse_args()
    torch.set_num_threads(1)

    with tempfile.TemporaryDirectory() as tmp:
        logs = Path(tmp) / "navsim_logs" / "trainval"
        logs.mkdir(parents=True)
        for k in range(args.logs):
            write_log(logs / f"log_{k:04d}.pkl", toy_drive_frames(args.frames, f"log_{k:04d}", seed=k))
        log_mb = sum(p.stat().st_size for p in logs.iterdir()) / 1e6

        def datamodule():
            dm = WaltDataModule(
                {"train": {"logs_dir": str(logs)}}, index_dir=f"{tmp}/index", batch_size=args.batch, progress=False
            )
            dm.setup()
            return dm

        t = time.perf_counter()
        dm = datamodule()
        build_s = time.perf_counter() - t
        t = time.perf_counter()
        datamodule()
        cached_s = time.perf_counter() - t
        n = len(dm.datasets["train"])
        index_loader = dm.train_dataloader()
        pickle_loader = DataLoader(
            PickleDataset(dm.datasets["train"].index), batch_size=args.batch, shuffle=True, drop_last=True
        )
        index_rates, pickle_rates = [], []
        for _ in range(args.repeats):
            index_rates.append(samples_per_second(index_loader, n))
            pickle_rates.append(samples_per_second(pickle_loader, args.pickle_samples))

    idx, pkl = statistics.median(index_rates), statistics.median(pickle_rates)
    cpu = cpu_name()
    index_runs = ", ".join(f"{r:,.0f}" for r in index_rates)
    pickle_runs = ", ".join(f"{r:,.0f}" for r in pickle_rates)
    table = f"""# DataModule throughput: scene index vs. re-reading pickles

Command: `python experiments/benchmarks/datamodule_throughput.py --logs {args.logs} --frames {args.frames} \
--batch {args.batch} --repeats {args.repeats}`

Machine: {cpu}, {torch.get_num_threads()} torch thread, `num_workers=0`, torch {torch.__version__},
numpy {np.__version__}, Python {platform.python_version()}.

Data: {args.logs} toy logs x {args.frames} frames ({log_mb:.1f} MB of pickles; real OpenScene logs carry
camera and box metadata and are larger), `frame_interval=1` -> {n} scenes, batch {args.batch}.

| path | samples/s (median of {args.repeats}) | runs |
|---|---:|---|
| scene index (`WaltDataModule.train_dataloader`, `__getitems__`) | {idx:,.0f} | {index_runs} |
| re-read the log pickle per item (`read_log` + cut) | {pkl:,.0f} | {pickle_runs} |

Ratio (index / pickle): **{idx / pkl:,.0f}x**.

Index build from the pickles: {build_s:.2f} s cold, {cached_s:.3f} s from its cache.
"""
    Path(args.out).write_text(table)
    print(table)


if __name__ == "__main__":
    main()
