"""Where a `walt-train` run spends its CPU time, stage by stage, from a py-spy profile.

    py-spy record --subprocesses --rate 50 --format raw -o run.txt -- walt-train experiment=walt paths.root=DIR
    python experiments/benchmarks/profile_summary.py run.txt --stages DIR/logs/all/runs/<run>/stages.json \
        [--out FILE.md]

py-spy samples every process of the run (the main process and the worker processes the world,
the BEV rasters, the reference and the scorer start) ``rate`` times a second; each sample is one
stack. A sample belongs to the stage whose ``run_<stage>`` frame it contains, or, in a worker
process, to the stage its worker function serves. For each stage the table gives the CPU seconds
sampled, the share of the run, and the functions with the most samples at the top of the stack
(self time) and on it (inclusive, walt's own functions).
"""

from __future__ import annotations

import argparse
import json
import re
from collections import Counter, defaultdict
from pathlib import Path

FRAME = re.compile(r"^(?P<func>.+?) \((?P<file>[^():]+):(?P<line>\d+)\)$")
STAGE_FRAME = {
    "run_world": "world",
    "run_data": "data",
    "run_world_model": "world_model",
    "run_tokens": "tokens",
    "run_tokenizer": "tokenizer",
    "run_planner": "planner",
    "run_reference": "reference",
    "run_eval": "eval",
}
WORKER_FILES = (  # (path fragment, stage) for stacks of worker processes
    ("walt/data/synth/", "world"),
    ("walt/world_model/bev", "world_model"),
    ("walt/eval/reference", "reference"),
    ("walt/eval/", "eval"),
    ("walt/data/index", "data"),
)


def parse(path: Path):
    for line in path.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack:
            continue
        frames = []
        for f in stack.split(";"):
            m = FRAME.match(f.strip())
            frames.append((m["func"], m["file"]) if m else (f.strip(), ""))
        yield frames, int(count)


def stage_of(frames) -> str:
    for func, file in frames:
        if func in STAGE_FRAME and "walt/stages/" in file:
            return STAGE_FRAME[func]
    files = [file for _, file in frames]
    for fragment, stage in WORKER_FILES:  # the first listed fragment found anywhere in the stack
        if any(fragment in file for file in files):
            return stage
    return "other (startup, imports, idle workers)"


def short(func: str, file: str) -> str:
    file = file.split("site-packages/")[-1].split("src/")[-1]
    return f"`{func}` ({file})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("profile", type=Path)
    ap.add_argument("--stages", type=Path, help="the run's stages.json (wall seconds per stage)")
    ap.add_argument("--rate", type=float, default=50.0, help="py-spy's --rate")
    ap.add_argument("--top", type=int, default=8)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    samples, self_time, inclusive = Counter(), defaultdict(Counter), defaultdict(Counter)
    for frames, count in parse(args.profile):
        stage = stage_of(frames)
        samples[stage] += count
        if frames:
            self_time[stage][short(*frames[-1])] += count
        seen = {short(*f) for f in frames if "walt/" in f[1] and "walt/cli" not in f[1]}
        for name in seen:
            inclusive[stage][name] += count
    wall = json.loads(args.stages.read_text())["seconds"] if args.stages else {}
    total = sum(samples.values())
    order = [s for s in STAGE_FRAME.values() if s in samples] + [s for s in samples if s not in STAGE_FRAME.values()]
    lines = [
        "| stage | wall s | CPU s sampled | share | top self time | top walt functions (inclusive) |",
        "|---|---:|---:|---:|---|---|",
    ]
    for stage in order:
        n = samples[stage]
        tops = "<br>".join(f"{100 * c / n:.0f}% {name}" for name, c in self_time[stage].most_common(args.top))
        incl = "<br>".join(f"{100 * c / n:.0f}% {name}" for name, c in inclusive[stage].most_common(args.top))
        w = f"{wall[stage]:.0f}" if stage in wall else "–"
        lines.append(f"| {stage} | {w} | {n / args.rate:.0f} | {100 * n / total:.1f}% | {tops} | {incl} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
