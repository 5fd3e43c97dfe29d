"""What the tracker's speed-fit matrix changes in the scores: rescore stored plans with a textbook
first-difference penalty instead of the matrix navsim computes with (``simulate.navsim_jerk_matrix``).

Reads the eval entries of one world in a stage store (every planner's stored test plans and the
``human`` / ``constant_velocity`` baselines, scored by the current scorer), recomputes the PDM-Closed
references and every score with the textbook matrix swapped in (in this process only; the scorer has
one tracker, navsim's), and prints both sets of PDMS / EPDMS side by side.

    python experiments/diagnostics/tracker_change.py --store walt-outputs/store [--split test] [--out FILE.md]
"""

from __future__ import annotations

import argparse
import importlib
import json
import tempfile
from pathlib import Path

import numpy as np

from walt.eval.predictions import load_predictions
from walt.eval.score import summarize
from walt.eval.split import compute_references, metric_cache_paths, score_split
from walt.stages.reference import SCORER_VERSION


def textbook_difference_matrix(rows: int) -> np.ndarray:
    """(rows, rows + 1) first differences: what navsim's ``_make_banded_difference_matrix`` documents."""
    return np.diff(np.eye(rows + 1), axis=0)


def eval_entries(store: Path, split: str) -> tuple[str, dict[str, Path]]:
    """(world hash, {agent: entry}) of the current scorer's eval entries on the newest world's references."""
    found = []
    for summary in sorted((store / "eval").glob("*/summary.json")):
        s = json.loads(summary.read_text())
        if s.get("scorer") == SCORER_VERSION and s.get("split") == split:
            found.append((summary.stat().st_mtime, s["stage_hashes"], s["agent"], summary.parent))
    worlds = [(t, h["reference"], h["world"]) for t, h, _, _ in found if "world" in h]
    if not worlds:
        raise SystemExit(f"{store}/eval: no baseline entries of scorer {SCORER_VERSION!r} for split {split}")
    _, reference, world = max(worlds)
    ours = sorted((agent, path) for _, h, agent, path in found if h["reference"] == reference)
    return world, dict(ours)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", type=Path, required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--world", help="world hash (default: the newest world with eval entries)")
    ap.add_argument("--references", type=Path, help="npz of the textbook references: read if it exists, else written")
    ap.add_argument("--references-only", action="store_true", help="compute --references and stop")
    ap.add_argument("--agents", nargs="*", help="only these agents (default: every entry)")
    args = ap.parse_args()
    world, entries = (args.world, {}) if args.references_only else eval_entries(args.store, args.split)
    world_dir = args.store / "world" / (args.world or world)
    paths = metric_cache_paths(world_dir / "metric_cache" / args.split)
    # this process only (workers=1 below); the module, not walt.eval.simulate the function
    importlib.import_module("walt.eval.simulate").navsim_jerk_matrix = textbook_difference_matrix
    if args.references and args.references.is_file():
        refs = np.load(args.references)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            refs = compute_references(paths, Path(tmp), world_dir / "maps", workers=1)
        if args.references:
            np.savez(args.references, **refs)
    if args.references_only:
        return
    references = dict(zip(refs["tokens"].tolist(), refs["poses"], strict=True))
    lines = [
        f"world {world}, split {args.split}, {len(paths)} scenes; scores in %",
        "",
        "| agent | PDMS navsim's matrix | PDMS textbook | Δ | EPDMS navsim's matrix | EPDMS textbook | Δ |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for agent, entry in entries.items():
        if args.agents and agent not in args.agents:
            continue
        stored = json.loads((entry / "summary.json").read_text())
        plan = stored["stage_hashes"].get("plan")  # the plans stage plan made (older entries kept their own)
        predictions = (
            entry.parent.parent / "plan" / plan / "plans.npz" if plan else entry / "predictions" / f"{args.split}.pkl"
        )
        plans = load_predictions(predictions) if predictions.is_file() else agent
        textbook = summarize(score_split(paths, plans, references, workers=1, progress=False))
        a, b = 100 * stored["v1_pdms"], 100 * textbook["v1_pdms"]
        c, d = 100 * stored["v2_epdms"], 100 * textbook["v2_epdms"]
        lines.append(f"| {agent} | {a:.2f} | {b:.2f} | {a - b:+.2f} | {c:.2f} | {d:.2f} | {c - d:+.2f} |")
        print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    if args.out:  # before printing, so a closed pipe (| head) does not lose the file
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
