"""PDM score and PDM-Closed speed per core: walt against navsim's own scorer and against an earlier walt.

    python experiments/benchmarks/pdm_speed.py [--repeats 5] [--against REV] [--navsim FILE.npz] [--out FILE.md]

Inputs are the differential harness's (``experiments/results/pdm_exactness/inputs.npz``: 120
embedded-world scenes with injected objects; the logged human's plan is scored against the
scene's PDM-Closed reference, as navsim's ``pdm_score`` does, the human filter on for v2). Every
timing runs in a fresh process with one thread (``OMP_NUM_THREADS=1`` etc.), so the numbers are
per core; the settings are interleaved over ``--repeats`` and the table shows medians.

- walt scores all scenes in one call (``score_scenes``, batched across scenes) and one scene per
  call; the time per scene is the call's time over its scenes.
- navsim's per-scene ``pdm_score`` times come from a run of its unmodified code on the same inputs
  (``--navsim``: the harness runner's output, by default the committed ``navsim_outputs.npz``;
  see ``experiments/results/pdm_exactness/README.md``).
- ``--against REV`` also times the walt of git revision REV (checked out into a temporary
  worktree) on the same inputs: the scorer and PDM-Closed before and after a change.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

from revisions import ROOT, one_thread_env, walt_sources

HARNESS = ROOT / "experiments" / "pdm_exactness"
NAVSIM = ROOT / "experiments" / "results" / "pdm_exactness" / "navsim_outputs.npz"

CHILD = r"""
import json, sys, time, importlib.util
import numpy as np
from dataclasses import replace
spec = importlib.util.spec_from_file_location("harness", sys.argv[1]); h = importlib.util.module_from_spec(spec)
spec.loader.exec_module(h)
from walt.eval.score import score_scenes
from walt.eval.reference import pdm_closed
z = h.load(h.INPUTS)
scenes = h.walt_scenes(z)
human = np.flatnonzero(z["prop_kind"] == "human")
plans = z["prop_plan"][human]
scored = [scenes[s] for s in z["prop_scene"][human]]
out = {}
for v in ("v1", "v2"):
    t = time.perf_counter()
    score_scenes(scored, plans, (v,))
    out[f"batch_{v}"] = (time.perf_counter() - t) / len(scored)
    t = time.perf_counter()
    for i in range(len(scored)):
        score_scenes(scored[i : i + 1], plans[i : i + 1], (v,))
    out[f"single_{v}"] = (time.perf_counter() - t) / len(scored)
stripped = [replace(s, reference=None) for s in scenes[:40]]
t = time.perf_counter()
for s in stripped:
    pdm_closed(s)
out["pdm_closed"] = (time.perf_counter() - t) / len(stripped)
print(json.dumps(out))
"""


def run_child(src: Path) -> dict:
    env = one_thread_env(src)
    harness = src.parent / "experiments" / "pdm_exactness" / "harness.py"
    if not harness.is_file():  # an old revision without the harness: use this checkout's (same inputs)
        harness = HARNESS / "harness.py"
    res = subprocess.run([sys.executable, "-c", CHILD, str(harness)], env=env, capture_output=True, text=True)
    if res.returncode:
        raise RuntimeError(res.stderr[-3000:])
    return json.loads(res.stdout.strip().splitlines()[-1])


def navsim_times(path: Path) -> dict:
    import numpy as np

    z = np.load(path)
    return {v: float(np.median(z[f"time_{v}_pipeline_s"])) for v in ("v1", "v2")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--against", help="a git revision to time too (e.g. HEAD~3)")
    ap.add_argument("--navsim", type=Path, default=NAVSIM)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    with walt_sources(args.against) as sources:
        runs = {name: [] for name in sources}
        for _ in range(args.repeats):  # interleaved: every revision sees the same machine load
            for name, src in sources.items():
                runs[name].append(run_child(src))
                print(name, runs[name][-1], flush=True)
    navsim = navsim_times(args.navsim)
    med = {name: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for name, rs in runs.items()}
    lines = [
        "| scorer | v1.1 PDMS (ms/scene) | × navsim | v2.2 EPDMS (ms/scene) | × navsim | PDM-Closed (ms/scene) |",
        "|---|---:|---:|---:|---:|---:|",
        f"| navsim `pdm_score` (its code, one scene per call) | {1e3 * navsim['v1']:.2f} | 1.0 | "
        f"{1e3 * navsim['v2']:.2f} | 1.0 | – |",
    ]
    for name, m in med.items():
        for mode in ("batch", "single"):
            label = f"{name}, {'all scenes in one call' if mode == 'batch' else 'one scene per call'}"
            pdm = f"{1e3 * m['pdm_closed']:.1f}" if mode == "batch" else "–"
            lines.append(
                f"| {label} | {1e3 * m[f'{mode}_v1']:.2f} | {navsim['v1'] / m[f'{mode}_v1']:.1f} | "
                f"{1e3 * m[f'{mode}_v2']:.2f} | {navsim['v2'] / m[f'{mode}_v2']:.1f} | {pdm} |"
            )
    from walt.utils.machine import describe

    source = args.navsim.relative_to(ROOT) if args.navsim.is_relative_to(ROOT) else args.navsim
    text = (
        "# PDM score and PDM-Closed per core: walt and navsim\n\n"
        f"Machine: {describe()}; one thread per process. Command: `python experiments/benchmarks/pdm_speed.py "
        f"--repeats {args.repeats}{' --against ' + args.against if args.against else ''}`.\n"
        f"Inputs: the differential harness's 120 scenes (human plan against PDM-Closed, human filter on in v2); "
        f"PDM-Closed on 40 of them. Medians of {args.repeats} interleaved runs; navsim's times: median per "
        f"scene of `pdm_score` in `{source}`.\n\n" + "\n".join(lines) + "\n"
    )
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
