"""Embedded-world generation speed per core, against an earlier walt, with a byte-identity check.

    python experiments/benchmarks/world_speed.py [--logs 30] [--repeats 5] [--against REV] [--out FILE.md]

Each timing runs in a fresh process with one thread and one generator process: it writes the first
``--logs`` logs of every split of the default world (simulation, labels, checks, NAVSIM logs, maps,
metric caches for val/test) into a temporary folder and reports seconds per log. With ``--against
REV`` the walt of git revision REV (checked out into a temporary worktree) runs the same logs,
interleaved with the current tree over ``--repeats``; the table shows medians and the ratio, and
the benchmark fails unless both wrote byte-identical files (the world is keyed by its config, so a
speed-up must not change a single bit).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

from revisions import one_thread_env, walt_sources

CHILD = r"""
import hashlib, json, sys, tempfile, time
from pathlib import Path
from walt.data.synth.config import SPLITS, WorldConfig
from walt.data.synth.generate import make_log, template_plan
cfg, n = WorldConfig(workers=1, progress=False), int(sys.argv[1])
root = Path(tempfile.mkdtemp(prefix="walt-world-speed-"))
jobs = [(split, i, t) for split in SPLITS for i, t in enumerate(template_plan(cfg, split)[:n])]
start = time.perf_counter()
for split, i, template in jobs:
    make_log(cfg, split, i, str(root), template)
seconds = time.perf_counter() - start
digest = hashlib.sha256()
for p in sorted(q for q in root.rglob("*") if q.is_file()):
    data = p.read_bytes()
    if p.relative_to(root).parts[0] == "done":  # the marker's key order is not part of the world
        data = json.dumps(json.loads(data), sort_keys=True).encode()
    digest.update(str(p.relative_to(root)).encode() + b"\0" + data)
print(json.dumps({"seconds_per_log": seconds / len(jobs), "logs": len(jobs), "sha256": digest.hexdigest()}))
"""


def run_child(src: Path, logs: int) -> dict:
    cmd = [sys.executable, "-c", CHILD, str(logs)]
    res = subprocess.run(cmd, env=one_thread_env(src), capture_output=True, text=True)
    if res.returncode:
        raise SystemExit(f"world generation failed with {src}:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=int, default=30, help="logs per split")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--against", help="a git revision to time too (e.g. HEAD~3)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    with walt_sources(args.against) as sources:
        runs = {name: [] for name in sources}
        for _ in range(args.repeats):  # interleaved: both see the same machine load
            for name, src in sources.items():
                runs[name].append(run_child(src, args.logs))
                print(name, runs[name][-1], flush=True)
    digests = {r["sha256"] for rs in runs.values() for r in rs}
    medians = {name: statistics.median(r["seconds_per_log"] for r in rs) for name, rs in runs.items()}
    base = medians.get(f"walt {args.against}") if args.against else None
    rows = [
        f"| {name} | {1e3 * s:.1f} | {1 / s:.2f} | {f'{base / s:.2f}x' if base else '–'} |"
        for name, s in medians.items()
    ]
    from walt.utils.machine import describe

    text = (
        "# Embedded-world generation per core\n\n"
        f"Machine: {describe()}. Command: `python experiments/benchmarks/world_speed.py --logs {args.logs} "
        f"--repeats {args.repeats}{' --against ' + args.against if args.against else ''}`.\n"
        f"The first {args.logs} logs of each split of the default world ({next(iter(runs.values()))[0]['logs']} logs: "
        "simulation, labels, checks, NAVSIM logs, maps, val/test metric caches), one process, one thread; "
        f"medians of {args.repeats} interleaved runs.\n\n"
        "| code | ms per log | logs/s/core | speed-up |\n|---|---:|---:|---:|\n"
        + "\n".join(rows)
        + "\n\n"
        + (
            f"Written files byte-identical across all runs: {'yes' if len(digests) == 1 else 'NO'} "
            f"(sha256 {sorted(digests)[0][:16]}…).\n"
        )
    )
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    if len(digests) != 1:
        raise SystemExit("the revisions wrote different worlds")


if __name__ == "__main__":
    main()
