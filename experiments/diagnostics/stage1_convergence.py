"""Stage 1's convergence: each tokenizer run's val curves (ADE, heading, EC's four signals) against steps,
the convergence criterion on its last epochs, and the setting the criterion chooses.

    python experiments/diagnostics/stage1_convergence.py SETTING=SWEEP_DIR [SETTING=SWEEP_DIR ...] \
        [--split-by tokenizer.optim.lr] [--tail 5] [--band 1.2] [--out experiments/results/stage1_convergence]

A SWEEP_DIR is a ``walt-train -m stage=tokenizer ...`` sweep folder (``experiments/grid/stage1_convergence.sh``
writes one per setting); each job folder's ``tb/tokenizer_<objective>/`` events are read. ``--split-by KEY``
makes one setting per value of that override (the peak sweep: ``tokenizer.optim.lr``). Every curve read
is also written to ``<out>.csv`` (setting, objective, seed, tag, step, value), and such a file is read back
in place of a sweep folder (``SETTING=<file>.csv``: that setting's runs; ``<file>.csv``: all of them), so
a result can be combined with later sweeps once the logs are gone.

The criterion, the same for every tokenizer: a run has converged when the last ``--tail`` epochs' val ADE
lie within ``--band`` times their median (max <= band x median and min >= median / band); a setting
qualifies when every run of it (every objective, every seed) has; among those, the lowest median val ADE
(over the last epochs, averaged over its runs) wins.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

from walt.utils.machine import provenance  # noqa: E402

TAGS = {
    "val/ade": "val ADE (m)",
    "val/heading_deg": "heading (deg)",
    "val/kin_acceleration": "accel. (m/s²)",
    "val/kin_jerk": "jerk (m/s³)",
    "val/kin_yaw_rate": "yaw rate (rad/s)",
    "val/kin_yaw_acceleration": "yaw accel. (rad/s²)",
}


@dataclass
class Run:
    setting: str
    objective: str
    seed: int
    curves: dict[str, list[tuple[int, float]]] = field(default_factory=dict)

    def last(self, tag: str, n: int) -> list[float]:
        return [v for _, v in self.curves.get(tag, [])[-n:]]

    def band(self, n: int) -> tuple[float, float, float]:
        """(min, median, max) of the last ``n`` epochs' val ADE."""
        values = self.last("val/ade", n)
        return min(values), statistics.median(values), max(values)

    def converged(self, n: int, band: float) -> bool:
        low, mid, high = self.band(n)
        return len(self.last("val/ade", n)) == n and high <= band * mid and low >= mid / band


def read_curves(job: Path) -> tuple[str, dict[str, list[tuple[int, float]]]]:
    folders = sorted((job / "tb").glob("tokenizer_*"))
    if len(folders) != 1:
        raise SystemExit(f"{job}: expected one tb/tokenizer_*/ folder, found {[f.name for f in folders]}")
    out: dict[str, list[tuple[int, float]]] = {t: [] for t in TAGS}
    for events in sorted(folders[0].glob("events.out.tfevents.*")):  # a resumed run writes another file
        ea = EventAccumulator(str(events), size_guidance={"scalars": 0})
        ea.Reload()
        for tag in TAGS:
            if tag in ea.Tags()["scalars"]:
                out[tag] += [(e.step, e.value) for e in ea.Scalars(tag)]
    if not out["val/ade"]:
        raise SystemExit(f"{folders[0]}: no val/ade logged")
    return folders[0].name.removeprefix("tokenizer_"), {t: sorted(set(v)) for t, v in out.items()}


def overrides(job: Path) -> dict[str, str]:
    """The overrides a sweep job's folder is named by (its path below the sweep folder)."""
    return dict(part.split("=", 1) for part in job.as_posix().split(",") if "=" in part)


def planned_epochs(job: Path) -> int:
    from omegaconf import OmegaConf

    return int(OmegaConf.load(job / ".hydra" / "config.yaml").tokenizer.train.epochs)


def write_csv(runs: list[Run], path: Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["setting", "objective", "seed", "tag", "step", "value"])
        for r in runs:
            for tag, points in r.curves.items():
                w.writerows([r.setting, r.objective, r.seed, tag, step, repr(value)] for step, value in points)


def read_csv(path: Path, setting: str | None) -> list[Run]:
    """The runs of a ``write_csv`` file (only ``setting``'s, if given)."""
    runs: dict[tuple[str, str, int], Run] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            if setting is not None and row["setting"] != setting:
                continue
            key = (row["setting"], row["objective"], int(row["seed"]))
            run = runs.setdefault(key, Run(*key, curves={t: [] for t in TAGS}))
            run.curves.setdefault(row["tag"], []).append((int(row["step"]), float(row["value"])))
    if not runs:
        raise SystemExit(f"{path}: no runs{f' of setting {setting!r}' if setting else ''}")
    return list(runs.values())


def read_runs(items: list[str], split_by: str | None) -> list[Run]:
    runs = []
    for item in items:
        setting, _, sweep = item.rpartition("=") if item.endswith(".csv") else item.partition("=")
        if sweep.endswith(".csv"):
            runs += read_csv(Path(sweep), setting or None)
            continue
        # a job's folder is named by its overrides, and a group override (tokenizer/optim=paper) nests it
        jobs = sorted(
            {c.parent.parent for c in Path(sweep).rglob(".hydra/config.yaml") if (c.parent.parent / "tb").is_dir()}
        )
        for job in jobs:
            o = overrides(job.relative_to(sweep))
            objective, curves = read_curves(job)
            if len(curves["val/ade"]) < planned_epochs(job):  # still training (or stopped): not a result yet
                print(f"skipped {job.name}: {len(curves['val/ade'])} of {planned_epochs(job)} epochs", file=sys.stderr)
                continue
            name = f"{setting} {split_by.rsplit('.', 1)[-1]}={o[split_by]}" if split_by else setting
            runs.append(Run(name, objective, int(o.get("seed", 0)), curves))
    if not runs:
        raise SystemExit(f"no tokenizer runs below {items}")
    return runs


def choose(runs: list[Run], tail: int, band: float) -> tuple[str | None, dict[str, tuple[bool, float]]]:
    """``(the chosen setting or None, {setting: (every run converged, mean of the runs' medians)})``."""
    summary = {}
    for setting in dict.fromkeys(r.setting for r in runs):
        mine = [r for r in runs if r.setting == setting]
        summary[setting] = (all(r.converged(tail, band) for r in mine), statistics.mean(r.band(tail)[1] for r in mine))
    qualified = {s: m for s, (ok, m) in summary.items() if ok}
    return (min(qualified, key=qualified.get) if qualified else None), summary


def figure(runs: list[Run], out: Path) -> None:
    objectives = list(dict.fromkeys(r.objective for r in runs))
    settings = list(dict.fromkeys(r.setting for r in runs))
    colours = {s: plt.cm.tab10(i % 10) for i, s in enumerate(settings)}
    tags = list(TAGS)
    fig, axes = plt.subplots(
        len(objectives), len(tags), figsize=(3.3 * len(tags), 2.8 * len(objectives)), squeeze=False
    )
    for row, objective in enumerate(objectives):
        for col, tag in enumerate(tags):
            ax = axes[row, col]
            for r in (r for r in runs if r.objective == objective):
                if r.curves.get(tag):
                    steps, values = zip(*r.curves[tag], strict=True)
                    ax.plot(steps, values, color=colours[r.setting], lw=0.9, alpha=0.85, label=f"{r.setting} s{r.seed}")
            ax.set_yscale("log")
            ax.set_title(f"{objective}: {TAGS[tag]}", fontsize=8)
            ax.tick_params(labelsize=6)
            ax.set_xlabel("step", fontsize=7)
    handles = [plt.Line2D([], [], color=colours[s], label=s) for s in settings]
    fig.legend(handles=handles, loc="lower center", ncol=min(4, len(settings)), fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.savefig(out.with_suffix(".png"), dpi=90)
    plt.close(fig)


def table(runs: list[Run], tail: int, band: float) -> list[str]:
    head = ["setting", "objective", "seed", "epochs", "final val ADE", f"last {tail}: median [min, max]", "converged"]
    head += [TAGS[t] for t in list(TAGS)[1:]]
    lines = ["| " + " | ".join(head) + " |", "|---|---|---:|---:|---:|---|---|" + "---:|" * (len(TAGS) - 1)]
    for r in runs:
        low, mid, high = r.band(tail)
        finals = [f"{r.curves[t][-1][1]:.3g}" if r.curves.get(t) else "–" for t in list(TAGS)[1:]]
        lines.append(
            f"| {r.setting} | {r.objective} | {r.seed} | {len(r.curves['val/ade'])} | "
            f"{r.curves['val/ade'][-1][1]:.3f} | "
            f"{mid:.3f} [{low:.3f}, {high:.3f}] | {'yes' if r.converged(tail, band) else 'no'} | "
            + " | ".join(finals)
            + " |"
        )
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweeps", nargs="+", help="SETTING=SWEEP_DIR")
    ap.add_argument("--split-by", default=None, help="one setting per value of this override (e.g. tokenizer.optim.lr)")
    ap.add_argument("--tail", type=int, default=5)
    ap.add_argument("--band", type=float, default=1.2)
    ap.add_argument("--out", type=Path, default=Path("experiments/results/stage1_convergence"))
    ap.add_argument("--print-choice", action="store_true", help="print only the chosen setting's value of --split-by")
    args = ap.parse_args()
    started = time.perf_counter()
    runs = read_runs(args.sweeps, args.split_by)
    chosen, summary = choose(runs, args.tail, args.band)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    figure(runs, args.out)
    write_csv(runs, args.out.with_suffix(".csv"))
    lines = [
        f"# Stage 1 convergence: {args.out.stem}",
        "",
        f"![curves]({args.out.with_suffix('.png').name})",
        "",
        f"Criterion: a run has converged when its last {args.tail} epochs' val ADE lie within {args.band}x of their "
        "median; a setting qualifies when every run of it has; the lowest median val ADE (mean over its runs) wins.",
        "",
        "| setting | runs | every run converged | mean median val ADE (m) |",
        "|---|---:|---|---:|",
    ]
    for setting, (ok, mid) in summary.items():
        n = sum(r.setting == setting for r in runs)
        lines.append(f"| {setting} | {n} | {'yes' if ok else 'no'} | {mid:.3f} |")
    lines += ["", f"Chosen: **{chosen or 'none qualifies'}**.", "", *table(runs, args.tail, args.band), ""]
    lines += provenance("experiments/diagnostics/stage1_convergence.py", sys.argv[1:], time.perf_counter() - started)
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    if args.print_choice:  # for a script: the chosen value, or nothing (exit 1) when no setting qualifies
        if chosen is None:
            sys.exit(1)
        print(chosen.rsplit("=", 1)[-1] if args.split_by else chosen)
        return
    print("\n".join(lines[: 9 + len(summary) + 2]))


if __name__ == "__main__":
    main()
