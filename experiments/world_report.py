"""Report on a generated embedded world: class balance, command x behaviour, label rule vs recorded
labels, the expert's clean-scene rates and the generation time.

    walt-synth                                   # the default preset (scale=default)
    python experiments/world_report.py --world <store>/world/<hash> [--out experiments/results/embedded_world.md]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from walt.data.behavior import BEHAVIOR_CLASSES, OTHER
from walt.data.index import SceneFilter, SceneIndex
from walt.utils.machine import describe

NAMES = [*BEHAVIOR_CLASSES, "other"]
COMMANDS = ("left", "straight", "right", "unknown")


def _idx(b: int) -> int:
    return len(BEHAVIOR_CLASSES) if b == OTHER else b


def _table(rows: list[str], cols: list[str], cells) -> list[str]:
    out = ["| | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
    out += [f"| {r} | " + " | ".join(str(c) for c in cells[i]) + " |" for i, r in enumerate(rows)]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", required=True, help="the world's stage-store folder")
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "embedded_world.md"))
    args = parser.parse_args()
    root = Path(args.world)
    summary = json.loads((root / "world.json").read_text())
    manifest = json.loads((root / "stage.json").read_text())
    lines = [
        "# The embedded world (default preset)",
        "",
        "Commands: `walt-synth` (scale=default, world.seed=0, 2 worker processes), then "
        f"`python experiments/world_report.py --world <store>/world/{root.name}`.",
        "",
        f"Machine: {describe()}. "
        f"Generation wall time: **{summary['seconds']:.0f} s** with {summary['workers']} workers "
        f"(`build_seconds` {manifest['build_seconds']:.0f} s in the stage manifest).",
        "",
    ]
    splits = summary["splits"]
    lines += ["## Scenes and class balance (recorded labels)", ""]
    cols = list(splits)
    cells = [[splits[s]["logs"] for s in cols], [splits[s]["scenes"] for s in cols]]
    for name in NAMES:
        row = []
        for s in cols:
            count, total = splits[s]["behavior"][name], max(splits[s]["scenes"], 1)
            row.append(f"{count} ({100 * count / total:.1f}%)")
        cells.append(row)
    cells.append([splits[s]["braking"] for s in cols])
    cells.append([splits[s]["curve"] for s in cols])
    lines += _table(["logs", "scenes", *NAMES, "tag braking", "tag curve"], cols, cells) + [""]

    lines += ["## Driving command x behaviour (all splits)", ""]
    cxb = np.zeros((len(NAMES), 4), dtype=int)
    for s in cols:
        for i, name in enumerate(NAMES):
            for j, c in enumerate(COMMANDS):
                cxb[i, j] += splits[s]["command_x_behavior"][name][c]
    lines += _table(NAMES, list(COMMANDS), cxb.tolist()) + [""]
    lines += [
        "Lane changes are commanded `straight`, as NAVSIM's command rule (20 m look-ahead, 2 m lateral) "
        "has it; turns are commanded left/right once the turn is within 20 m of route centerline.",
        "",
    ]

    lines += ["## The label rule (real logs) vs the recorded labels", ""]
    conf = np.zeros((len(NAMES), len(NAMES)), dtype=int)
    for split in cols:
        logs = sorted((root / "navsim_logs" / split).glob("*.pkl"))
        index = SceneIndex.build(logs, SceneFilter(frame_interval=1), progress=False)
        for rec, rule in zip(index.arrays["behavior"], index.arrays["behavior_rule"], strict=True):
            conf[_idx(int(rec)), _idx(int(rule))] += 1
    agree = np.trace(conf) / conf.sum()
    lines += [
        f"Rows: recorded class; columns: `walt.data.behavior.label_behavior`. Agreement **{100 * agree:.1f}%**.",
        "",
    ]
    lines += _table(NAMES, NAMES, conf.tolist()) + [""]
    lines += [
        "Turns, starts and standing agree almost exactly. Most disagreement is lane changes that are "
        "still under way at 4 s with the heading not yet turning back: from the trajectory alone they "
        "look like the entry of a bend, so the rule calls them `straight` (it has no map); the recorded "
        "label knows the lane boundary is crossed within the 4 s.",
        "",
    ]

    lines += [
        "## The expert's clean-scene rates",
        "",
        "Fraction of scenes whose 4 s future (10 Hz simulator states, the scorer's Pacifica footprint) "
        "stays inside ROADBLOCK ∪ INTERSECTION, overlaps no other box, never touches an on-route red "
        "connector, and keeps its centre in route lanes.",
        "",
    ]
    checks = sorted(next(iter(splits.values()))["clean_rate"])
    lines += _table(checks, cols, [[f"{100 * splits[s]['clean_rate'][c]:.2f}%" for s in cols] for c in checks])
    lines += ["", "## Templates (logs per split)", ""]
    templates = sorted({t for s in cols for t in splits[s]["templates"]})
    lines += _table(templates, cols, [[splits[s]["templates"].get(t, 0) for s in cols] for t in templates])
    lines += [
        "",
        "## Preview",
        "",
        "`walt-synth preview=9` renders scenes like these (test split; orange: ego with its "
        "history, purple: the logged 4 s future, blue: other vehicles with their history faded, connectors "
        "green/red by light):",
        "",
        "![nine test scenes](embedded_world_preview.png)",
    ]
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
