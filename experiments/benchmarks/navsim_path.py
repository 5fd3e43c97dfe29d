"""Times of each step of the real NAVSIM path (README "Your NAVSIM data and your world model").

    python experiments/benchmarks/navsim_path.py [--scales tiny default] [--workdir DIR] [--out FILE.md]

The embedded world of each scale stands in for OpenScene: its NAVSIM-format logs are generated once
(``walt-synth``, not part of the path and not timed as one of its steps) and then read with
``data=navsim``, train and test splits as navsim's own (no val). The world model is
``walt.world_model.external:PastProjection`` (a seeded random projection of the past, 64 tokens x
128 on an 8 x 8 grid, the embedded world model's shape), so the times are walt's: encoding, Stage 1
and Stage 2, planning, store checks. Steps, as the README runs them: ``walt-cache`` on train and the
first half of the test logs, ``walt-cache verify``, ``walt-train experiment=walt`` (tokenizer,
planner, plan), ``walt-cache`` again with every test log (only the new scenes are encoded),
``walt-train stage=plan`` on the whole test split, and the submission pickle written by
``walt/navsim_agent.py`` in a Python without walt, against the stand-ins of navsim's classes in
``tests/helpers.py`` (navsim's devkit is not installed here). Every command runs once, in its own
process, one after the other, with nothing else running.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
BIN = Path(sys.executable).parent


def run(cmd: list[str], cwd: Path, env: dict | None = None) -> tuple[float, str]:
    started = time.perf_counter()
    out = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env=env)
    seconds = time.perf_counter() - started
    if out.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed ({out.returncode}):\n{out.stderr[-4000:]}")
    return seconds, out.stdout + out.stderr


def latest_run(work: Path) -> Path:
    return max((work / "walt-outputs" / "logs").glob("*/runs/*/stages.json"), key=lambda p: p.parent.name).parent


def measure(scale: str, work: Path) -> dict:
    from helpers import navsim_stand_ins

    work.mkdir(parents=True, exist_ok=True)
    quiet = ["world.progress=false"]
    world_s, _ = run([str(BIN / "walt-synth"), f"scale={scale}", *quiet], work)
    (logs,) = (work / "walt-outputs" / "store" / "world").glob("*/navsim_logs")
    tests = sorted(p.stem for p in (logs / "test").glob("*.pkl"))
    store = work / "stores" / "past"
    common = [
        "data=navsim",
        f"data.splits.train.logs_dir={logs / 'train'}",
        f"data.splits.test.logs_dir={logs / 'test'}",
        "world_model=external",
        "world_model.name=past_projection",
        f"world_model.store={store}",
        "world_model.config_hash=past-projection-0",
        "world_model.encoder=walt.world_model.external:PastProjection",
        "world_model.encoder_args={tokens:64,width:128}",
        "world_model.grid=[8,8]",
        f"scale={scale}",
        "data.progress=false",
        "world_model.progress=false",
        "plan.progress=false",
        "trainer.enable_progress_bar=false",
    ]
    half = [*common, f"data.splits.test.logs=[{','.join(tests[: len(tests) // 2])}]"]
    steps: dict[str, float] = {}
    steps["walt-cache (train + half of test)"], _ = run([str(BIN / "walt-cache"), *half], work)
    steps["walt-cache verify"], _ = run([str(BIN / "walt-cache"), "verify", str(store)], work)
    total, _ = run([str(BIN / "walt-train"), "experiment=walt", *half], work)
    record = json.loads((latest_run(work) / "stages.json").read_text())
    for stage in ("tokenizer", "planner", "plan"):
        steps[f"walt-train experiment=walt: {stage}"] = record["seconds"][stage]
    steps["walt-train experiment=walt (whole command)"] = total
    steps["walt-cache (the other half of test added)"], _ = run([str(BIN / "walt-cache"), *common], work)
    steps["walt-train stage=plan (whole test split)"], _ = run(
        [str(BIN / "walt-train"), "experiment=walt", "stage=plan", *common], work
    )
    result = json.loads((latest_run(work) / "results.json").read_text())
    plans = Path(result["plans"]["plans"])
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"PYTHONPATH": str(navsim_stand_ins(work))}
    meta = ["--team-name", "T", "--authors", "A", "--email", "a@b.c", "--institution", "I", "--country", "C"]
    cmd = [sys.executable, "-m", "navsim.agents.walt_navsim_agent", "submission", str(plans), str(work / "sub.pkl")]
    steps["submission pickle (adapter, v2 keys)"], _ = run([*cmd, "--version", "v2", *meta], work, env)
    manifest = json.loads((store / "manifest.json").read_text())
    return {
        "scale": scale,
        "world_s": world_s,
        "steps": steps,
        "scenes": {"stored": manifest["rows"], "test": result["plans"]["scenes"]},
        "open_loop": result["plans"]["open_loop"],
    }


def table(results: list[dict]) -> str:
    lines = ["| step | " + " | ".join(r["scale"] for r in results) + " |", "|---|" + "---:|" * len(results)]
    for step in results[0]["steps"]:
        lines.append(f"| {step} | " + " | ".join(f"{r['steps'][step]:.1f} s" for r in results) + " |")
    lines.append(
        "| scenes in the store / test scenes planned | "
        + " | ".join(f"{r['scenes']['stored']:,} / {r['scenes']['test']:,}" for r in results)
        + " |"
    )
    lines.append(
        "| (not a step: generating the embedded logs) | " + " | ".join(f"{r['world_s']:.1f} s" for r in results) + " |"
    )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scales", nargs="+", default=["tiny", "default"])
    parser.add_argument("--workdir", default=None, help="where the worlds and stores go (default: a temp folder)")
    parser.add_argument("--out", default=None, help="write the markdown table here")
    args = parser.parse_args()
    base = Path(args.workdir) if args.workdir else Path(os.environ.get("TMPDIR", "/tmp")) / "walt-navsim-path"
    results = []
    for scale in args.scales:
        work = base / scale
        shutil.rmtree(work, ignore_errors=True)
        results.append(measure(scale, work))
        print(json.dumps(results[-1], indent=1), flush=True)
    text = (
        f"{table(results)}\n\nMachine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}. Command: `python experiments/benchmarks/navsim_path.py "
        f"--scales {' '.join(args.scales)}`.\n"
    )
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
