"""Training-step cost of the world model, Stage 1 and Stage 2 in fp32 and bf16 (and with torch.compile).

    python experiments/benchmarks/training_precision.py [--device cpu|cuda] [--scale default|paper]
        [--precision 32-true bf16-mixed] [--compile] [--repeats 5] [--steps 20] [--out FILE.md]

Each task is built from the shipped config exactly as its stage builds it (``model_config`` +
``WorldModelPretraining``, ``build_task``, ``build_planner``) and trained on synthetic batches held in
memory (no data loading), so the numbers are the models' cost. ``bf16-mixed`` is what Lightning's
``Trainer(precision="bf16-mixed")`` does: the step under ``torch.autocast(dtype=torch.bfloat16)``,
weights and optimiser in fp32. Reports per task and setting the median over ``--repeats`` of the
median step time of ``--steps`` steps (after 5 warm-up steps), samples/s, the speed-up against fp32
measured in the same run, the FLOPs of one training step (``torch.utils.flop_counter``: forward and
backward), the achieved TFLOP/s, peak memory on CUDA and, with ``--peak-tflops``, the MFU.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from torch.utils.flop_counter import FlopCounterMode

from walt._conf import config_dir
from walt.utils.machine import describe


def _cfg(experiment: str, scale: str):
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        return compose("train", overrides=[f"experiment={experiment}", f"scale={scale}"])


def _trajectories(n: int, g: torch.Generator) -> dict[str, torch.Tensor]:
    t = torch.linspace(0.5, 5.0, 10)
    speed = 2 + 10 * torch.rand(n, 1, generator=g)
    curv = 0.04 * (torch.rand(n, 1, generator=g) - 0.5)
    yaw = curv * speed * t
    future = torch.stack([speed * t, 0.5 * curv * (speed * t) ** 2, yaw], -1)
    history = torch.stack([-speed * torch.tensor([1.5, 1.0, 0.5, 0.0]), torch.zeros(n, 4), torch.zeros(n, 4)], -1)
    return {"trajectory": future[:, :8], "future": future, "history": history}


def world_model_case(scale: str, device: str):
    from walt.stages.world_model import model_config
    from walt.tasks.world_model import WorldModelPretraining

    cfg = _cfg("walt", scale)
    task = WorldModelPretraining(model=model_config(cfg), pos_weight=cfg.world_model.pos_weight, optim={}).to(device)
    n, m = int(cfg.world_model.train.batch_size), task.net.cfg
    g = torch.Generator().manual_seed(0)
    batch = {
        "bev": (torch.rand(n, m.in_channels, m.raster, m.raster, generator=g) < 0.1).float(),
        "future": (torch.rand(n, m.out_channels, m.raster, m.raster, generator=g) < 0.05).float(),
    }
    batch = batch_on(batch, device)
    return task, batch, lambda step: task._loss(batch)[0], n


def batch_on(batch: dict, device: str) -> dict:
    return {k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}


def _scene_batch(cfg, n: int, device: str, d_w: int, grid: tuple[int, int]) -> dict:
    g = torch.Generator().manual_seed(0)
    batch = _trajectories(n, g) | {
        "wm_tokens": torch.randn(n, grid[0] * grid[1], d_w, generator=g).half(),
        "ego_status": torch.randn(n, 8, generator=g),
        "scene_idx": torch.arange(n),
        "log_idx": torch.arange(n) // 4,
    }
    return batch_on(batch, device)


def tokenizer_case(scale: str, device: str):
    from walt.stages.tokenizer import build_task

    cfg = _cfg("walt", scale)
    d_w, grid = int(cfg.world_model.model.d_model), (int(cfg.world_model.model.grid),) * 2
    task = build_task(cfg, (grid[0] * grid[1], d_w)).to(device)
    n = int(cfg.tokenizer.train.batch_size)
    batch = _scene_batch(cfg, n, device, d_w, grid)
    task.tokenizer.set_normalization(batch["trajectory"])
    return task, batch, lambda step: task.objective(task.tokenizer, batch, 0, step)[0].total, n


def planner_case(scale: str, device: str):
    from walt.stages.planner import build_planner
    from walt.utils.config import arguments

    cfg = _cfg("walt", scale)
    d_w, grid = int(cfg.world_model.model.d_model), (int(cfg.world_model.model.grid),) * 2
    task = build_planner(cfg, d_w, grid, arguments(cfg.tokenizer.model)).to(device)
    n = int(cfg.planner.train.batch_size)
    batch = _scene_batch(cfg, n, device, d_w, grid)
    task.target.fit(batch["trajectory"])
    return task, batch, lambda step: task.objective(task.net, task.target, batch, step).total, n


WARMUP = 5  # steps before timing (oneDNN builds its bf16 kernels on the first calls)
CASES = {"world_model": world_model_case, "tokenizer": tokenizer_case, "planner": planner_case}


def _autocast(device: str, precision: str):
    if precision == "bf16-mixed":
        return torch.autocast(device_type=device, dtype=torch.bfloat16)
    if precision != "32-true":
        raise ValueError(f"unknown precision {precision!r}")
    return contextlib.nullcontext()


def _sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def time_steps(name: str, scale: str, device: str, precision: str, compiled: bool, steps: int) -> dict:
    torch.manual_seed(0)
    task, batch, loss_fn, n = CASES[name](scale, device)
    task.train()
    params = [p for p in task.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-4)
    if compiled:  # the network's forward (the objective's keyed draws stay eager)
        for name in ("net", "tokenizer"):
            if isinstance(getattr(task, name, None), torch.nn.Module):
                setattr(task, name, torch.compile(getattr(task, name)))
    fn = loss_fn

    def step(i: int) -> None:
        with _autocast(device, precision):
            loss = fn(i)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    if device == "cuda":
        torch.cuda.reset_peak_memory_stats()
    t0 = time.perf_counter()
    for i in range(WARMUP):
        step(i)
    _sync(device)
    warmup_s = time.perf_counter() - t0  # with --compile: compiling forward and backward
    times = []
    for i in range(steps):
        t0 = time.perf_counter()
        step(WARMUP + i)
        _sync(device)
        times.append(time.perf_counter() - t0)
    with FlopCounterMode(display=False) as counter, _autocast(device, precision):
        loss_fn(0).backward()
    opt.zero_grad(set_to_none=True)
    out = {"step_s": statistics.median(times), "warmup_s": warmup_s, "batch": n, "flops": counter.get_total_flops()}
    if device == "cuda":
        out["peak_gib"] = torch.cuda.max_memory_allocated() / 2**30
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--scale", default="default")
    ap.add_argument("--precision", nargs="+", default=["32-true", "bf16-mixed"])
    ap.add_argument("--compile", action="store_true", help="also time each precision with torch.compile")
    ap.add_argument("--tasks", nargs="+", default=list(CASES))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--threads", type=int, help="torch.set_num_threads (CPU)")
    ap.add_argument("--peak-tflops", type=float, help="the device's dense bf16 peak, for MFU (H100/H200 SXM: 989)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    settings = [(p, False) for p in args.precision] + ([(p, True) for p in args.precision] if args.compile else [])
    rows = []
    for name in args.tasks:
        results = {setting: [] for setting in settings}
        for _ in range(args.repeats):  # interleaved: every setting sees the same machine load
            for precision, compiled in settings:
                results[(precision, compiled)].append(
                    time_steps(name, args.scale, args.device, precision, compiled, args.steps)
                )
        base = (
            statistics.median(r["step_s"] for r in results[("32-true", False)])
            if ("32-true", False) in results
            else None
        )
        for (precision, compiled), rs in results.items():
            step_s = statistics.median(r["step_s"] for r in rs)
            flops, n = rs[0]["flops"], rs[0]["batch"]
            tflops = flops / step_s / 1e12
            cells = [
                name,
                precision + (" + compile" if compiled else ""),
                f"{1e3 * step_s:.1f}",
                f"{n / step_s:,.0f}",
                f"{base / step_s:.2f}x" if base else "–",
                f"{flops / 1e9:.1f}",
                f"{tflops:.3f}",
                f"{rs[0]['warmup_s']:.1f}",
                f"{rs[0].get('peak_gib', float('nan')):.2f}",
                f"{100 * tflops / args.peak_tflops:.1f}%" if args.peak_tflops else "–",
            ]
            rows.append("| " + " | ".join(cells) + " |")
            print(rows[-1], flush=True)
    header = (
        "| task | precision | step (ms) | samples/s | vs fp32 | GFLOP/step | TFLOP/s | first 5 steps (s) "
        "| peak GiB | MFU |\n"
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"
    )
    dev = torch.cuda.get_device_name() if args.device == "cuda" else describe()
    text = (
        f"# Training-step cost by precision ({args.scale} preset, {args.device})\n\n"
        f"Machine: {dev}; torch {torch.__version__}, {torch.get_num_threads()} intra-op threads.\n"
        f"Command: `python experiments/benchmarks/training_precision.py --device {args.device} --scale {args.scale} "
        f"--precision {' '.join(args.precision)}{' --compile' if args.compile else ''} --repeats {args.repeats} "
        f"--steps {args.steps}`\nMedian over {args.repeats} interleaved repeats of the median of {args.steps} steps "
        "(after 5 warm-up steps); synthetic batches at the preset's global batch, no data loading. "
        "'first 5 steps': the warm-up of the first repeat (with compile: compiling forward and backward; "
        "later repeats reuse inductor's on-disk cache).\n\n"
        f"{header}\n" + "\n".join(rows) + "\n"
    )
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)


if __name__ == "__main__":
    main()
