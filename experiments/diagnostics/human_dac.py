"""Where the tracked human leaves the drivable area: every scene of a split whose logged expert,
replayed through the scorer's tracker, fails DAC, with the corner, the step, how far outside the
drivable area (roadblocks + intersections) it is and the scene's template.

    python experiments/diagnostics/human_dac.py --world <store>/world/<hash> [--split test] [--out FILE.md]
"""

from __future__ import annotations

import argparse
import collections
import pickle
from pathlib import Path

import numpy as np
import shapely

from walt.eval import ScoringScene
from walt.eval import metrics as m
from walt.eval.metric_cache import read_metric_cache
from walt.eval.simulate import simulate_plans
from walt.eval.split import metric_cache_paths

CORNERS = ("front-left", "rear-left", "rear-right", "front-right")


def templates(world: Path, split: str) -> dict[str, str]:
    """scene token -> template, from the logs' recorded labels."""
    out = {}
    for log in sorted((world / "navsim_logs" / split).glob("*.pkl")):
        with open(log, "rb") as f:
            frames = pickle.load(f)  # the project's own logs
        for fr in frames:
            if "walt" in fr:
                out[fr["token"]] = fr["walt"].get("template", "?")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", type=Path, required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    paths = metric_cache_paths(args.world / "metric_cache" / args.split)
    names = templates(args.world, args.split)
    rows, per_template = [], collections.Counter()
    total = collections.Counter()
    for token, path in sorted(paths.items()):
        scene = ScoringScene.from_cache(read_metric_cache(path), str(path))
        states = simulate_plans(scene.ego_state[None], scene.human_trajectory[None], start_us=scene.timestamp_us)
        area = m.ego_area(scene, states)
        total[names.get(token, "?")] += 1
        if not area.non_drivable.any():
            continue
        drivable = shapely.union_all(scene.drivable)
        corners = area.corners[0, :, :4]  # (41, 4, 2)
        out = ~shapely.contains_xy(drivable, corners[..., 0], corners[..., 1])
        dist = np.where(out, shapely.distance(drivable, shapely.points(corners)), 0.0)
        t, c = np.unravel_index(int(dist.argmax()), dist.shape)
        per_template[names.get(token, "?")] += 1
        rows.append((token, names.get(token, "?"), CORNERS[c], 0.1 * t, float(dist.max())))
    n = sum(total.values())
    lines = [
        f"# Human DAC failures on `{args.split}` of {args.world.name}: {len(rows)} of {n} scenes "
        f"(DAC {100 * (1 - len(rows) / n):.2f}%)",
        "",
        "| template | scenes | DAC failures |",
        "|---|---:|---:|",
        *[f"| {k} | {total[k]} | {per_template[k]} |" for k in sorted(total)],
        "",
        "| token | template | corner | t (s) | outside (m) |",
        "|---|---|---|---:|---:|",
        *[f"| {a} | {b} | {c} | {d:.1f} | {e:.3f} |" for a, b, c, d, e in rows],
    ]
    text = "\n".join(lines) + "\n"
    if args.out:  # before printing, so a closed pipe (| head) does not lose the file
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
