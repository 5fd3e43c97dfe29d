"""``walt-report <sweep dir> [<sweep dir> ...]``: the paper's tables from sweeps' ``results.json`` files.

Table 3 (NAVSIM v1.1: NC, DAC, EP, TTC, C, PDMS) and Table 2 (v2.2: NC, DAC, DDC, TLC, EP, TTC,
LK, HC, EC, EPDMS) as mean ± std over seeds with the number of seeds; each variant's paired
difference (PDMS, EPDMS, EC) to the baseline (``raw``, or ``--baseline``; same seed, same scene)
with a 95% interval from a bootstrap that resamples whole logs, and the interval's half-width: the
smallest difference this design can tell from zero (``--switch SUFFIX`` adds each ``<variant><SUFFIX>``
paired with ``<variant>``: a switch's effect on every variant); the human and constant-velocity rows; the
FLOPs table. A variant is a run's ``experiment_name`` (a sweep of a switch can name its runs, e.g.
``experiment_name=walt_centred``). Printed and written to ``<first dir>/report.md`` (or ``--out``).

``--archive DIR`` also copies each reported run's ``results.json`` and per-scene scores to
``DIR/<experiment>/seed<seed>/`` (``RunResult.archive``): a folder that this command reads like a sweep,
without the store, e.g. to commit a study's scores and report them later beside new seeds.
"""

from __future__ import annotations

import argparse
import contextlib
from collections import defaultdict
from pathlib import Path

import numpy as np

from walt.eval.score import TABLE_COLUMNS
from walt.experiments import BASELINE, CONTROL, EXPERIMENTS
from walt.stages.results import RunResult, read_results

COLUMNS = {"pdms": TABLE_COLUMNS["v1"], "epdms": TABLE_COLUMNS["v2"]}


def find_results(*roots: Path) -> list[RunResult]:
    """The runs below each of ``roots`` scored with both versions (eval.version=both)."""
    runs = []
    for root in roots:
        with contextlib.suppress(FileNotFoundError):  # a root without results adds none
            runs += [r for r in read_results(root) if r.scored and r.experiment]
    if not runs:
        where = ", ".join(map(str, roots))
        raise SystemExit(f"{where}: no results.json with scores below it (run walt-train -m experiment=... first)")
    return runs


def _latest_per_key(runs: list[RunResult]) -> dict[tuple[str, int], RunResult]:
    """One run per (experiment, seed): a rerun of the same configuration replaces an earlier one."""
    return {(r.experiment, r.seed): r for r in sorted(runs, key=lambda r: r.path)}


def _fmt(values: list[float]) -> str:
    v = 100 * np.asarray(values, dtype=np.float64)
    return f"{v.mean():.1f} ± {v.std(ddof=1):.1f}" if len(v) > 1 else f"{v.mean():.1f}"


def scene_differences(
    runs: dict[tuple[str, int], dict], variant: str, column: str, baseline: str = BASELINE
) -> dict[tuple[int, str], tuple[float, str]]:
    """(seed, scene token) -> (variant - baseline, log name) for every seed with both runs; scenes without a
    value in either run (EC of a log's first scene) are left out."""
    out = {}
    for s in sorted(s for (e, s) in runs if e == variant and (baseline, s) in runs):
        a, b = runs[(variant, s)].scene_rows(), runs[(baseline, s)].scene_rows()
        for token, row in a.items():
            if token in b and row[column] != "" and b[token][column] != "":
                out[(s, token)] = (float(row[column]) - float(b[token][column]), row["log_name"])
    return out


def log_bootstrap(pairs: dict[tuple[int, str], tuple[float, str]], n_boot: int, seed: int):
    """Mean of the paired values and a 95% interval from a bootstrap that resamples logs (each drawn log
    brings all its (seed, scene) pairs): ``(mean, lo, hi, seeds)`` (seeds: how many have a pair), or None
    without pairs."""
    if not pairs:
        return None
    diffs = np.asarray([d for d, _ in pairs.values()])
    names, inverse = np.unique(np.asarray([log for _, log in pairs.values()]), return_inverse=True)
    sums = np.bincount(inverse, weights=diffs, minlength=len(names))
    counts = np.bincount(inverse, minlength=len(names))
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(names), size=(n_boot, len(names)))
    boot = sums[draws].sum(1) / counts[draws].sum(1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return float(diffs.mean()), float(lo), float(hi), len({s for s, _ in pairs})


def paired_difference(
    runs: dict[tuple[str, int], dict], variant: str, column: str, n_boot: int, seed: int, baseline: str = BASELINE
) -> tuple[float, float, float, int] | None:
    """Mean (variant - baseline) over (seed, scene) pairs and a 95% bootstrap interval resampling logs;
    scenes without a value in either run (EC of a log's first scene) are left out."""
    return log_bootstrap(scene_differences(runs, variant, column, baseline), n_boot, seed)


def difference_of_differences(
    runs: dict[tuple[str, int], dict],
    reference: dict[tuple[str, int], dict],
    variant: str,
    column: str,
    n_boot: int,
    seed: int,
    baseline: str = BASELINE,
) -> tuple[float, float, float, int] | None:
    """How much (variant - baseline) changes from ``reference``'s runs to ``runs`` (e.g. two world models'
    sweeps on the same test scenes): the mean over the (seed, scene) pairs both have of
    (variant - baseline in runs) - (variant - baseline in reference), with the same log bootstrap."""
    here = scene_differences(runs, variant, column, baseline)
    there = scene_differences(reference, variant, column, baseline)
    return log_bootstrap({k: (d - there[k][0], log) for k, (d, log) in here.items() if k in there}, n_boot, seed)


def _flops_table(runs) -> list[str]:
    """One row per distinct planner shape among the runs."""
    lines = [
        "",
        "## FLOPs per sample and denoising step (trajectory head, world model excluded)",
        "",
        "| planner | raw step (MFLOPs) | latent step | decoder | latent + decoder | reduction |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    seen = set()
    for r in runs:
        f = r.get("flops")
        if not f:
            continue
        key = (f["raw_step"], f["latent_step"], f["decoder"])
        if key in seen:
            continue
        seen.add(key)
        shape = r["config"]["planner"]["model"]
        lines.append(
            f"| H {shape['hidden']}, {shape['dual_blocks']}+{shape['single_blocks']} blocks, "
            f"{r['planner'].get('condition_tokens', '?')} condition tokens | {f['raw_step'] / 1e6:.2f} | "
            f"{f['latent_step'] / 1e6:.2f} | {f['decoder'] / 1e6:.2f} | {f['latent_step_with_decoder'] / 1e6:.2f} | "
            f"{100 * f['reduction']:.1f}% |"
        )
    return lines


def _difference_table(runs, title: str, pairs: list[tuple[str, str]], n_boot: int, seed: int) -> list[str]:
    """One row per (variant, baseline) pair: mean paired Δ PDMS, EPDMS, EC with 95% interval and half-width."""
    lines = [
        f"## {title}",
        "",
        f"Mean over (seed, scene) pairs, in points; 95% interval from a bootstrap over logs ({n_boot} resamples); "
        "± is the interval's half-width, the smallest difference this design tells from zero "
        "(a difference well inside it is not evidence either way).",
        "",
        "| variant | to | seeds | Δ PDMS | 95% CI | ± | Δ EPDMS | 95% CI | ± | Δ EC | 95% CI | ± |",
        "|---|---|---:|---:|---|---:|---:|---|---:|---:|---|---:|",
    ]
    for e, base in pairs:
        ds = [paired_difference(runs, e, c, n_boot, seed, base) for c in ("v1_pdms", "v2_epdms", "v2_ec")]
        if ds[0] is None:
            lines.append(f"| {e} | {base} | 0 | (no {base} run of the same seed) |" + " |" * 8)
            continue
        cells = [
            f"{100 * d[0]:+.2f} | [{100 * d[1]:+.2f}, {100 * d[2]:+.2f}] | {50 * (d[2] - d[1]):.2f}" if d else "– |  | "
            for d in ds  # a column without pairs (EC of runs without an EC pair): a dash
        ]
        lines.append(f"| {e} | {base} | {ds[0][3]} | " + " | ".join(cells) + " |")
    return lines


def report(
    roots: Path | list[Path], n_boot: int = 2000, seed: int = 0, baseline: str = BASELINE, switch: str | None = None
) -> str:
    """The tables as markdown. ``switch``: a suffix of experiment names (e.g. ``_zero_noise``); each
    variant ``<e><switch>`` found is also paired with ``<e>``, the effect of the switch per variant."""
    roots = [roots] if isinstance(roots, Path) else list(roots)
    runs = _latest_per_key(find_results(*roots))
    found = {e for e, _ in runs}
    experiments = [e for e in EXPERIMENTS if e in found] + sorted(found - set(EXPERIMENTS))
    by_exp = defaultdict(list)
    for (e, _), r in sorted(runs.items()):
        by_exp[e].append(r)
    lines = [f"# walt report: {', '.join(map(str, roots))}", ""]
    n_scenes = sorted({r["eval"]["scenes"] for r in runs.values()})
    lines += [
        f"{len(runs)} runs; scored split {sorted({r['eval']['split'] for r in runs.values()})}, "
        f"{n_scenes} scenes; scores in %, mean ± std over seeds (n = number of seeds).",
        "",
    ]
    for title, key in (("Table 3 — NAVSIM v1.1 (PDMS)", "pdms"), ("Table 2 — NAVSIM v2.2 (EPDMS, one-stage)", "epdms")):
        cols = COLUMNS[key]
        lines += [f"## {title}", "", "| variant | n | " + " | ".join(c.upper() for c in cols) + " |"]
        lines.append("|---|---:|" + "---:|" * len(cols))
        for e in experiments:
            rs = by_exp[e]
            lines.append(f"| {e} | {len(rs)} | " + " | ".join(_fmt([r[key][k] for r in rs]) for k in cols) + " |")
        for base in ("human", "constant_velocity"):  # the same for every run of a world
            scores = next((r["baselines"][base][key] for r in runs.values() if base in r.get("baselines", {})), None)
            if scores:
                lines.append(f"| {base} | – | " + " | ".join(f"{100 * scores[k]:.1f}" for k in cols) + " |")
        lines.append("")
    pairs = [(e, baseline) for e in experiments if e != baseline]
    lines += _difference_table(runs, f"Paired difference to {baseline} (same seed, same scene)", pairs, n_boot, seed)
    if switch:
        pairs = [(e + switch, e) for e in experiments if e + switch in found]
        title = f"Paired difference of each variant with the switch `{switch}` to the variant without it"
        lines += _difference_table(runs, title, pairs, n_boot, seed)
    lines += _flops_table(runs.values())
    raw, blind = by_exp.get(baseline), by_exp.get(CONTROL)
    if raw and blind:
        gap = 100 * (np.mean([r["pdms"]["pdms"] for r in raw]) - np.mean([r["pdms"]["pdms"] for r in blind]))
        if gap > 0:
            verdict = f"{baseline} beats blind by {gap:.1f} PDMS points: the world-model tokens inform the plans here."
        else:
            verdict = (
                f"{baseline} does not beat blind ({gap:+.1f} PDMS points): the world-model tokens are not used, "
                "so this world (or this scale) does not test WALT's premise."
            )
        lines += ["", verdict]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("roots", nargs="+", help="sweep directories (or any folders with results.json files below)")
    parser.add_argument("--out", help="where to write the markdown (default <first root>/report.md)")
    parser.add_argument(
        "--bootstrap", type=int, default=2000, help="resamples of the log bootstrap behind each interval (2000)"
    )
    parser.add_argument("--seed", type=int, default=0, help="the bootstrap's random seed (0)")
    parser.add_argument("--baseline", default=BASELINE, help=f"the variant differences are taken to ({BASELINE})")
    parser.add_argument(
        "--switch", help="also pair each variant <e><SWITCH> with <e>, e.g. --switch _zero_noise (runs named so)"
    )
    parser.add_argument("--archive", help="also copy each reported run's results.json and scenes.csv.gz here")
    args = parser.parse_args(argv)
    roots = [Path(r) for r in args.roots]
    if args.archive:
        for run in _latest_per_key(find_results(*roots)).values():
            print(f"archived {run.path} -> {run.archive(args.archive)}")
    text = report(roots, args.bootstrap, args.seed, args.baseline, args.switch)
    out = Path(args.out) if args.out else roots[0] / "report.md"
    from walt.utils.io import atomic_write_text

    atomic_write_text(out, text)
    print(text)
    print(f"written to {out}")


if __name__ == "__main__":
    main()
