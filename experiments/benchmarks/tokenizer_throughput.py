"""Stage 1 training throughput: optimiser steps of ae, walt and jepa per second on this machine.

    python experiments/benchmarks/tokenizer_throughput.py [--steps 60] [--warmup 10] [--repeats 3] [overrides ...]

Builds each experiment's Stage 1 LightningModule exactly as ``walt-train experiment=<e> stage=tokenizer``
does (same config, same ``build_task``) and trains it with a Lightning ``Trainer`` on synthetic batches
held in memory (trajectories, history, future, M = 64 x d_w = 128 world-model tokens), so the number is
the model's cost without data loading. Reports the median step time of each repeat's steps after the
warm-up, the median over repeats, and samples/s at the global batch of the config. Writes
experiments/results/tokenizer_throughput.md.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import lightning as L
import torch
from hydra import compose, initialize_config_dir

from walt._conf import config_dir
from walt.stages.tokenizer import build_task
from walt.utils.machine import describe

TEACHER = (64, 128)  # M tokens x d_w, the embedded world model's default


def synthetic_batches(n_batches: int, batch: int, seed: int = 0) -> list[dict[str, torch.Tensor]]:
    g = torch.Generator().manual_seed(seed)
    out = []
    for i in range(n_batches):
        t = torch.linspace(0.5, 5.0, 10)
        speed = 2 + 10 * torch.rand(batch, 1, generator=g)
        future = torch.stack([speed * t, torch.zeros(batch, 10), torch.zeros(batch, 10)], -1)
        history = torch.stack([-speed * torch.tensor([1.5, 1.0, 0.5, 0.0]), *[torch.zeros(batch, 4)] * 2], -1)
        idx = torch.arange(i * batch, (i + 1) * batch)
        out.append(
            {
                "trajectory": future[:, :8] + 0.1 * torch.randn(batch, 8, 3, generator=g),
                "history": history,
                "future": future,
                "wm_tokens": torch.randn(batch, *TEACHER, generator=g).half(),
                "scene_idx": idx,
                "log_idx": idx // 6,
            }
        )
    return out


class StepTimer(L.Callback):
    def __init__(self):
        self.times: list[float] = []

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self._t = time.perf_counter()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self.times.append(time.perf_counter() - self._t)


def time_experiment(experiment: str, overrides: list[str], steps: int, warmup: int) -> tuple[float, int]:
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose("train", overrides=[f"experiment={experiment}", *overrides])
    batch = int(cfg.tokenizer.train.batch_size)
    task = build_task(cfg, TEACHER)
    timer = StepTimer()
    trainer = L.Trainer(
        accelerator="cpu",
        devices=1,
        max_steps=steps + warmup,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        callbacks=[timer],
    )
    loader = torch.utils.data.DataLoader(synthetic_batches(steps + warmup, batch), batch_size=None)
    trainer.fit(task, loader)
    return statistics.median(timer.times[warmup:]), batch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("overrides", nargs="*")
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--out", default=str(Path(__file__).resolve().parents[1] / "results" / "tokenizer_throughput.md")
    )
    args = parser.parse_args()
    rows = []
    base = None
    for experiment in ("ae", "walt", "jepa"):
        runs = [time_experiment(experiment, args.overrides, args.steps, args.warmup) for _ in range(args.repeats)]
        step = statistics.median(r[0] for r in runs)
        batch = runs[0][1]
        base = base or step
        rows.append(f"| {experiment} | {batch} | {1e3 * step:.1f} | {batch / step:,.0f} | {step / base:.2f} |")
        print(rows[-1], flush=True)
    command = "python experiments/benchmarks/tokenizer_throughput.py " + " ".join(
        [f"--steps {args.steps}", f"--warmup {args.warmup}", f"--repeats {args.repeats}", *args.overrides]
    )
    text = "\n".join(
        [
            "# Stage 1 training throughput (synthetic in-memory batches, one process)",
            "",
            f"Command: `{command.strip()}`",
            "",
            f"Machine: {describe()}, torch {torch.__version__}, {torch.get_num_threads()} threads. Median step",
            "time (forward, backward, AdamW) over the steps after the warm-up, median of the repeats; the",
            "model config of `walt-train experiment=<e> stage=tokenizer`. Data loading is not included",
            "(`experiments/results/stage1.md` has the whole stage's samples/s).",
            "",
            "| experiment | global batch | step (ms) | samples/s | step / ae step |",
            "|---|---:|---:|---:|---:|",
            *rows,
            "",
        ]
    )
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
