"""Trajectory-head cost, raw vs. latent: FLOPs per denoising step (the paper's Table 4), training
step time and planning latency on this machine, side by side in one run.

    python experiments/benchmarks/planner_cost.py [--repeats 5] [--steps 20] [--batch 64]

FLOPs (``walt.analysis.flops``, meta device, math attention) per sample for three settings:
``default`` (the embedded run: hidden 128, 2 dual + 2 single blocks, the 8 x 8 x 128 world-model
grid pooled to 4 x 4, + ego token), ``paper`` with the embedded paper-scale world model (8 x 8 x 256,
every token), and ``paper`` with Epona's condition (hidden 1024, 1 + 1 blocks, 512 tokens of 2048
on a 16 x 32 grid, as Epona's per-frame image tokens), to compare with the paper's 30.5%.

Timings (``default`` preset, random inputs of the right shapes): training step (forward, backward,
AdamW) and a 10-step plan, batched and for one scene; medians over ``--repeats`` runs, raw and latent
interleaved in every run. Writes experiments/results/planner_cost.md.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import asdict
from pathlib import Path

import torch
from omegaconf import OmegaConf

from walt.analysis.flops import head_flops
from walt.models.tokenizer import TokenizerConfig, tokenizer_config
from walt.tasks.planner import PlannerTask
from walt.utils.machine import describe

DEFAULT = {"hidden": 128, "heads": 4, "dual_blocks": 2, "single_blocks": 2, "cond_pool": (4, 4)}
PAPER = {"hidden": 1024, "heads": 8, "dual_blocks": 1, "single_blocks": 1, "cond_pool": None}
SETTINGS = [  # name, planner, (M, d_w, grid), tokenizer
    ("default (embedded, 8x8 grid pooled to 4x4)", DEFAULT, (64, 128, (8, 8)), TokenizerConfig()),
    (
        "paper, embedded paper world model (8x8x256)",
        PAPER,
        (64, 256, (8, 8)),
        TokenizerConfig(hidden=256, depth=4, heads=8),
    ),
    (
        "paper, Epona-like condition (512 x 2048)",
        PAPER,
        (512, 2048, (16, 32)),
        TokenizerConfig(hidden=256, depth=4, heads=8),
    ),
]


def flops_rows() -> list[str]:
    rows = []
    for name, model, (m, d, grid), tok in SETTINGS:
        f = head_flops(model, m, d, grid, tok)
        rows.append(
            f"| {name} | {f.raw_step / 1e6:,.1f} | {f.latent_step / 1e6:,.1f} | {f.decoder / 1e6:,.2f} | "
            f"{f.latent_step_with_decoder / 1e6:,.1f} | {100 * f.reduction:.1f}% | "
            f"{100 * (1 - f.latent_step / f.raw_step):.1f}% | {100 * f.condition / f.raw_step:.1f}% |"
        )
    return rows


def batch_of(n: int) -> dict:
    g = torch.Generator().manual_seed(0)
    return {
        "trajectory": torch.randn(n, 8, 3, generator=g) * torch.tensor([10.0, 2.0, 0.2]),
        "wm_tokens": torch.randn(n, 64, 128, generator=g).half(),
        "ego_status": torch.randn(n, 8, generator=g),
        "scene_idx": torch.arange(n),
    }


def make(target: str) -> PlannerTask:
    """The default preset's planner, built from the shipped config as the stage builds it."""
    from hydra import compose, initialize_config_dir

    from walt._conf import config_dir
    from walt.stages.planner import build_planner

    experiment = {"raw": "raw", "latent": "ae"}[target]
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose("train", overrides=[f"experiment={experiment}"])
    torch.manual_seed(0)
    tok = asdict(tokenizer_config(OmegaConf.to_container(cfg.tokenizer.model, resolve=True)))
    task = build_planner(cfg, 128, (8, 8), tok if target == "latent" else None)
    task.target.fit(batch_of(512)["trajectory"])
    return task


def time_train(task: PlannerTask, batch: dict, steps: int) -> float:
    opt = torch.optim.AdamW([p for p in task.parameters() if p.requires_grad], lr=1e-4)
    task.train()
    times = []
    for i in range(steps + 3):
        t0 = time.perf_counter()
        loss = task.objective(task.net, task.target, batch, i).total
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    return statistics.median(times[3:])


def time_plan(task: PlannerTask, batch: dict, repeats: int = 5) -> float:
    task.eval()
    task.plan(batch)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        task.plan(batch)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=20, help="training steps timed per repeat")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "results" / "planner_cost.md"))
    args = parser.parse_args()
    tasks = {target: make(target) for target in ("raw", "latent")}
    big, one = batch_of(args.batch), batch_of(1)
    runs = {(target, what): [] for target in tasks for what in ("train", "plan", "plan1")}
    for r in range(args.repeats):
        for target, task in tasks.items():  # interleaved, so drift hits both alike
            runs[target, "train"].append(time_train(task, big, args.steps))
            runs[target, "plan"].append(time_plan(task, big))
            runs[target, "plan1"].append(time_plan(task, one))
        print(f"repeat {r + 1}/{args.repeats} done", flush=True)
    med = {k: statistics.median(v) for k, v in runs.items()}
    b = args.batch
    timing = [
        f"| training step, batch {b} (ms) | {1e3 * med['raw', 'train']:.1f} | {1e3 * med['latent', 'train']:.1f} | "
        f"{med['raw', 'train'] / med['latent', 'train']:.2f}x |",
        f"| training samples/s | {b / med['raw', 'train']:,.0f} | {b / med['latent', 'train']:,.0f} | |",
        f"| 10-step plan, batch {b} (ms per scene) | {1e3 * med['raw', 'plan'] / b:.2f} | "
        f"{1e3 * med['latent', 'plan'] / b:.2f} | {med['raw', 'plan'] / med['latent', 'plan']:.2f}x |",
        f"| 10-step plan, one scene (ms) | {1e3 * med['raw', 'plan1']:.1f} | {1e3 * med['latent', 'plan1']:.1f} | "
        f"{med['raw', 'plan1'] / med['latent', 'plan1']:.2f}x |",
    ]
    text = "\n".join(
        [
            "# Trajectory-head cost: raw vs. latent generation",
            "",
            f"Command: `python experiments/benchmarks/planner_cost.py --repeats {args.repeats} "
            f"--steps {args.steps} --batch {args.batch}`",
            "",
            f"Machine: {describe()}, torch {torch.__version__}, {torch.get_num_threads()} threads.",
            "",
            "## FLOPs per sample and denoising step (MFLOPs; world model excluded)",
            "",
            "The latent step includes one decoder pass, as the paper's Table 4 does (for an N-step plan",
            'the decoder runs once: N F_step + F_dec). "condition share" is the part of a raw step that',
            "only projects the world-model tokens (t-independent, computed once per plan by our sampler).",
            "",
            "| setting | raw step | latent step | decoder | latent + decoder | reduction | reduction w/o decoder "
            "| condition share |",
            "|---|---:|---:|---:|---:|---:|---:|---:|",
            *flops_rows(),
            "",
            "## Time on this machine (`default` preset, medians of the repeats)",
            "",
            "| | raw | latent | raw / latent |",
            "|---|---:|---:|---:|",
            *timing,
            "",
        ]
    )
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
