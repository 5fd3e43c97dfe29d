"""Does a shorter training budget change a variant's result beyond seed noise?

    python experiments/diagnostics/epoch_budget.py --setting NAME=RUN_DIR,RUN_DIR,... --setting NAME=... \
        [--out FILE.md]

Each ``RUN_DIR`` is a ``walt-train`` run folder (its ``results.json``) of one seed; the first setting
is the reference. For every metric the table gives each setting's mean ± std over its seeds and,
for every other setting, the paired difference to the reference (same seed): the mean over seeds
with a 95% t-interval over the seeds' differences (training noise), and a 95% bootstrap interval
that resamples whole logs of the pooled (seed, scene) pairs (scene noise; closed-loop metrics
only).
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np
from scipy import stats

from walt.stages.results import read_results

CLOSED_LOOP = {  # row name -> (results.json section, key, scenes.csv column)
    "PDMS": ("pdms", "pdms", "v1_pdms"),
    "NC": ("pdms", "nc", "v1_nc"),
    "DAC": ("pdms", "dac", "v1_dac"),
    "EP": ("pdms", "ep", "v1_ep"),
    "TTC": ("pdms", "ttc", "v1_ttc"),
    "EPDMS": ("epdms", "epdms", "v2_epdms"),
    "EC": ("epdms", "ec", None),  # only over the scenes with a predecessor: no per-scene pairing here
    "HC": ("epdms", "hc", "v2_hc"),
    "LK": ("epdms", "lk", "v2_lk"),
}
PERCENT = set(CLOSED_LOOP)


def run_of(folder: Path):
    runs = [r for r in read_results(folder) if r.path.parent == folder or r.path == folder / "results.json"]
    if len(runs) != 1:
        raise SystemExit(f"{folder}: expected one results.json, found {len(runs)}")
    return runs[0]


def metrics(run) -> dict[str, float]:
    data = json.loads(run.path.read_text())
    out = {name: float(data[sec][key]) for name, (sec, key, _) in CLOSED_LOOP.items()}
    out["planner val ADE (m)"] = float(data["open_loop"]["val"]["ade"])
    out["planner val FDE (m)"] = float(data["open_loop"]["val"]["fde"])
    if run.has("tokenizer"):
        val = run.entry("tokenizer").metrics()["metrics"]
        out["tokenizer val ADE (m)"] = float(val["val/ade"])
        if "val/align" in val:
            out["tokenizer val L_WALT"] = float(val["val/align"])
            out["tokenizer val retrieval top-1"] = float(val["val/retrieval_top1"])
    return out


def scenes(run) -> dict[str, dict]:
    with open(run.entry("eval").scenes) as f:
        return {row["token"]: row for row in csv.DictReader(f)}


def log_bootstrap(ref_runs, runs, column: str, n_boot: int = 2000, seed: int = 0) -> tuple[float, float]:
    diffs, logs = [], []
    for s, run in runs.items():
        a, b = scenes(run), scenes(ref_runs[s])
        for token, row in a.items():
            diffs.append(float(row[column]) - float(b[token][column]))
            logs.append(f"{s}/{row['log_name']}")
    diffs = np.asarray(diffs)
    names, inverse = np.unique(np.asarray(logs), return_inverse=True)
    sums = np.bincount(inverse, weights=diffs)
    counts = np.bincount(inverse)
    draws = np.random.default_rng(seed).integers(0, len(names), size=(n_boot, len(names)))
    lo, hi = np.percentile(sums[draws].sum(1) / counts[draws].sum(1), [2.5, 97.5])
    return float(lo), float(hi)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setting", action="append", required=True, help="NAME=RUN_DIR,RUN_DIR,...")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    settings: dict[str, dict[int, object]] = {}
    for spec in args.setting:
        name, dirs = spec.split("=", 1)
        runs = [run_of(Path(d)) for d in dirs.split(",")]
        settings[name] = {r.seed: r for r in runs}
    (ref_name, ref), others = next(iter(settings.items())), list(settings.items())[1:]
    values = {name: {s: metrics(r) for s, r in runs.items()} for name, runs in settings.items()}
    rows = list(next(iter(values[ref_name].values())))
    header = ["metric", *(f"{n} (seeds {','.join(map(str, sorted(v)))})" for n, v in settings.items())]
    for name, _ in others:
        header += [f"{name} − {ref_name}: paired Δ [95% t over seeds]", "[95% log bootstrap]"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        scale = 100.0 if row in PERCENT else 1.0
        cells = [row]
        for name in settings:
            v = scale * np.array([values[name][s].get(row, np.nan) for s in sorted(values[name])])
            cells.append(f"{v.mean():.3g} ± {v.std(ddof=1):.2g}" if len(v) > 1 else f"{v.mean():.3g}")
        for name, runs in others:
            common = sorted(set(runs) & set(ref))
            d = scale * np.array([values[name][s][row] - values[ref_name][s][row] for s in common])
            if len(d) > 1:
                half = stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d))
                cells.append(f"{d.mean():+.3g} [{d.mean() - half:+.3g}, {d.mean() + half:+.3g}]")
            else:
                cells.append(f"{d.mean():+.3g}" if len(d) else "–")
            column = CLOSED_LOOP.get(row, (None, None, None))[2]
            if column and common:
                lo, hi = log_bootstrap(ref, {s: runs[s] for s in common}, column)
                cells.append(f"[{100 * lo:+.2f}, {100 * hi:+.2f}]")
            else:
                cells.append("–")
        lines.append("| " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
