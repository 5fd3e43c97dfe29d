"""Start-up time of walt's commands, against an earlier walt: what every command pays before it works.

    python experiments/benchmarks/cli_startup.py [--repeats 7] [--against REV] [--out FILE.md]

Each timing is a fresh interpreter with one thread, run in an empty folder (nothing is built there):
``import walt.cli.train``; ``walt-train --help``; ``walt-train`` refusing an undeclared key (a
config error, the path of a mistyped override); ``walt-train stage=tokenizer`` on an empty store (the
full start-up check, then the one-line error that the world is not built); ``walt-eval --help``. With
``--against REV`` the walt of git revision REV (checked out into a temporary worktree) runs the same
commands, interleaved with this tree; the table shows medians and the ratio, and the benchmark fails
unless both trees answer each command with the same exit status.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from revisions import one_thread_env, walt_sources

COMMANDS = {
    "import walt.cli.train": ["-c", "import walt.cli.train"],
    "walt-train --help": ["-m", "walt.cli.train", "--help"],
    "walt-train with an undeclared key": ["-m", "walt.cli.train", "tokenizer.train.epocs=3"],
    "walt-train stage=tokenizer, empty store": ["-m", "walt.cli.train", "stage=tokenizer"],
    "walt-eval --help": ["-m", "walt.cli.eval", "--help"],
}


def run_once(src: Path, args: list[str]) -> tuple[float, int]:
    with tempfile.TemporaryDirectory(prefix="walt-startup-") as cwd:
        start = time.perf_counter()
        res = subprocess.run([sys.executable, *args], cwd=cwd, env=one_thread_env(src), capture_output=True)
        return time.perf_counter() - start, res.returncode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--against", help="a git revision to time too (e.g. HEAD~3)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    with walt_sources(args.against) as sources:
        seconds = {(name, cmd): [] for name in sources for cmd in COMMANDS}
        status: dict[str, set[int]] = {cmd: set() for cmd in COMMANDS}
        for _ in range(args.repeats):  # interleaved: both trees see the same machine load
            for cmd, argv in COMMANDS.items():
                for name, src in sources.items():
                    s, rc = run_once(src, argv)
                    seconds[name, cmd].append(s)
                    status[cmd].add(rc)
                    print(f"{name} | {cmd}: {s:.2f} s (exit {rc})", flush=True)
    differ = [cmd for cmd, rcs in status.items() if len(rcs) > 1]
    if differ:
        raise SystemExit(f"the trees answer these commands differently: {differ}")
    names = list(sources)
    header = "| command | " + " | ".join(f"{n} (s)" for n in names) + (" | ratio |" if len(names) > 1 else "")
    rows = [header, "|---|" + "---:|" * (len(names) + (len(names) > 1))]
    for cmd in COMMANDS:
        med = [statistics.median(seconds[n, cmd]) for n in names]
        ratio = f" {med[1] / med[0]:.2f}x |" if len(med) > 1 else ""
        rows.append(f"| {cmd} | " + " | ".join(f"{m:.2f}" for m in med) + " |" + ratio)
    from walt.utils.machine import describe

    text = (
        "# Start-up time of walt's commands\n\n"
        f"Machine: {describe()}. Command: `python experiments/benchmarks/cli_startup.py --repeats {args.repeats}"
        f"{' --against ' + args.against if args.against else ''}`. Medians of {args.repeats} fresh interpreters "
        "per command and tree (one thread, an empty folder, interleaved); the ratio is the earlier tree's "
        "time over this tree's.\n\n" + "\n".join(rows) + "\n"
    )
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
