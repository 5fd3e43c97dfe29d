"""PDM score throughput on the embedded world's test split: scenes per second per core, v1 and v2
(and the PDM-Closed reference separately), plus the whole split on all workers.

    walt-train stage=reference            # the default world and its references (once)
    python experiments/benchmarks/pdm_score_throughput.py [--scenes 200] [--repeats 3] [overrides ...]

Per-core rates: one process scores the first ``--scenes`` scenes of the split (the human plans)
with v1 only, v2 only and both, ``--repeats`` times interleaved; the reference is timed once on
the same scenes. Then the whole split is scored with both versions on ``eval.workers`` processes
(spawn start-up included). Writes experiments/results/pdm_score_throughput.md.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from hydra import compose, initialize_config_dir

from walt._conf import config_dir
from walt.eval.split import available_workers, metric_cache_paths, reference_chunk, score_split
from walt.stages.reference import build_references, load_references, split_metric_cache
from walt.utils.machine import describe


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("overrides", nargs="*")
    parser.add_argument("--scenes", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--out", default=str(Path(__file__).resolve().parents[1] / "results" / "pdm_score_throughput.md")
    )
    args = parser.parse_args()
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose("train", overrides=list(args.overrides))
    build_references(cfg)
    refs = load_references(cfg)
    paths = metric_cache_paths(split_metric_cache(cfg))
    subset = dict(sorted(paths.items())[: args.scenes])
    n = len(subset)
    times = {v: [] for v in ("v1", "v2", "both")}
    for r in range(args.repeats):
        for name, versions in (("v1", ("v1",)), ("v2", ("v2",)), ("both", ("v1", "v2"))):
            t0 = time.perf_counter()
            score_split(subset, "human", refs, versions, True, workers=1, progress=False)
            times[name].append(time.perf_counter() - t0)
        print(
            f"repeat {r + 1}/{args.repeats}: " + ", ".join(f"{k} {v[-1]:.1f} s" for k, v in times.items()), flush=True
        )
    t0 = time.perf_counter()
    reference_chunk(([str(p) for p in subset.values()], Path(cfg.eval.maps) if cfg.eval.maps else None))
    ref_s = time.perf_counter() - t0
    workers = available_workers(cfg.eval.workers)
    t0 = time.perf_counter()
    score_split(paths, "human", refs, ("v1", "v2"), True, workers=workers, progress=True)
    full_s = time.perf_counter() - t0
    med = {k: statistics.median(v) for k, v in times.items()}
    rows = [f"| scoring, {k} | {n / med[k]:.1f} | {1e3 * med[k] / n:.1f} |" for k in ("v1", "v2", "both")]
    rows.append(f"| PDM-Closed reference (15 proposals) | {n / ref_s:.1f} | {1e3 * ref_s / n:.1f} |")
    command = f"python experiments/benchmarks/pdm_score_throughput.py --scenes {args.scenes} --repeats {args.repeats}"
    command = " ".join([command, *args.overrides])
    text = f"""# PDM score throughput (embedded world, split {cfg.eval.split})

Command: `{command}`

Machine: {describe()}.

One process, the first {n} scenes of the split, the logged human's plans (medians of {args.repeats} runs;
the reference once):

| what | scenes/s per core | ms per scene |
|---|---:|---:|
{chr(10).join(rows)}

The whole split ({len(paths):,} scenes), v1 and v2, on {workers} worker processes: **{full_s:.1f} s**
({len(paths) / full_s:.1f} scenes/s, process start-up included).
"""
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
