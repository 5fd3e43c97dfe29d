"""BEV rasters per second on one core: history only (what encoding needs) and history + future targets.

    walt-synth                                                      # the default embedded world
    python experiments/benchmarks/bev_raster_throughput.py --world <store>/world/<hash> [--logs 100]

Log reading and map loading are included (as when the BEV cache is built). Writes
experiments/results/bev_raster_throughput.md.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from walt.data.navsim import read_log
from walt.utils.machine import describe
from walt.world_model.bev import Grid, MapLayers, Rasterizer


def run(logs, maps, future: bool) -> float:
    n, start = 0, time.perf_counter()
    for log in logs:
        frames = read_log(log)
        raster = Rasterizer(MapLayers.load(maps / f"{log.stem}.json"), Grid())
        for current in range(3, len(frames) - 10):
            raster.history(frames, current)
            if future:
                raster.future(frames, current)
            n += 1
    return n / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", required=True)
    parser.add_argument("--logs", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--out", default=str(Path(__file__).resolve().parents[1] / "results" / "bev_raster_throughput.md")
    )
    args = parser.parse_args()
    root = Path(args.world)
    logs = sorted((root / "navsim_logs" / "val").glob("*.pkl"))[: args.logs]
    hist = [run(logs, root / "maps", False) for _ in range(args.repeats)]
    both = [run(logs, root / "maps", True) for _ in range(args.repeats)]
    table = f"""# BEV rasterizer throughput

Command: `python experiments/benchmarks/bev_raster_throughput.py --world <store>/world/{root.name} --logs {args.logs}`

Machine: {describe()}; one process. {len(logs)} val logs of the default embedded world; 64 x 64 px at 1 m,
15 input channels (3 map layers + 3 dynamic layers x 4 history frames), 12 future channels.
Medians of {args.repeats} runs; reading the logs and maps included.

| raster | scenes/s | runs |
|---|---:|---|
| history (world-model input) | {statistics.median(hist):,.0f} | {", ".join(f"{r:,.0f}" for r in hist)} |
| history + future targets (pretraining) | {statistics.median(both):,.0f} | {", ".join(f"{r:,.0f}" for r in both)} |
"""
    Path(args.out).write_text(table)
    print(table)


if __name__ == "__main__":
    main()
