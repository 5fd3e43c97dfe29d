"""Stage 1 training curves from TensorBoard: alpha (L_WALT's logit scale), rec and L_WALT per step, for
the tokenizer runs below the given folders, as a PNG and a table of values at quarters of the run.

    python experiments/diagnostics/stage1_curves.py LABEL=RUN_FOLDER [LABEL=RUN_FOLDER ...] \
        [--tag train/alpha --tag train/rec --tag train/align] [--out experiments/results/stage1_curves]
        [--tail 10]

``--tail N`` adds the least, median and largest of each tag's last N values: how far a tag still
moves between the last epochs (e.g. ``--tag val/ade --tail 10``: the spread of the reconstruction
error a final checkpoint draws from, at the paper's fixed learning rate).

A RUN_FOLDER is a walt-train run (or sweep job) folder; its ``tb/tokenizer_<experiment>/`` events are read.
Several folders joined by ``:`` are one run (an interrupted run resumed in another folder).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

TAGS = ("train/alpha", "train/rec", "train/align")


def curves(run: Path, tags, experiment: str | None = None) -> dict[str, list[tuple[int, float]]]:
    """``{tag: [(step, value), ...]}`` from the run's ``tb/tokenizer_<experiment>/`` events (without an
    experiment: the run's one ``tb/tokenizer_*/`` folder)."""
    folders = [run / "tb" / f"tokenizer_{experiment}"] if experiment else sorted((run / "tb").glob("tokenizer_*"))
    if len(folders) > 1:
        raise ValueError(f"{run}: several tokenizer runs ({[f.name for f in folders]}); name one with --experiment")
    files = sorted(folders[0].glob("events.out.tfevents.*")) if folders else []
    if not files:
        wanted = f"tb/tokenizer_{experiment or '*'}/"
        raise FileNotFoundError(f"{run}: no {wanted} events (was Stage 1 trained in this run?)")
    out: dict[str, list[tuple[int, float]]] = {t: [] for t in tags}
    for f in files:  # a resumed run writes a second events file
        ea = EventAccumulator(str(f), size_guidance={"scalars": 0})
        ea.Reload()
        for t in tags:
            if t in ea.Tags()["scalars"]:
                out[t] += [(e.step, e.value) for e in ea.Scalars(t)]
    return {t: sorted(set(v)) for t, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="LABEL=RUN_FOLDER")
    ap.add_argument("--tag", action="append", default=None)
    ap.add_argument("--experiment", default=None, help="the tokenizer run to read (default: the only one)")
    ap.add_argument("--tail", type=int, default=0, help="also min / median / max of the last N values")
    ap.add_argument("--out", type=Path, default=Path("experiments/results/stage1_curves"))
    args = ap.parse_args()
    tags = tuple(args.tag or TAGS)
    data = {}
    for item in args.runs:
        label, _, folders = item.partition("=")
        parts = [curves(Path(f), tags, args.experiment) for f in folders.split(":")]
        data[label] = {t: sorted(set().union(*(p[t] for p in parts))) for t in tags}
    if empty := [t for t in tags if not any(d[t] for d in data.values())]:  # e.g. train/walt, L_WALT's old name
        raise SystemExit(f"no run logged {empty}: check the tag names (L_WALT is train/align, val/align)")
    fig, axes = plt.subplots(1, len(tags), figsize=(4.5 * len(tags), 3.4), squeeze=False)
    for ax, tag in zip(axes[0], tags, strict=True):
        for label, c in data.items():
            if c[tag]:
                ax.plot(*zip(*c[tag], strict=True), label=label)
        ax.set_title(tag)
        ax.set_xlabel("step")
        ax.set_yscale("log" if tag != "train/alpha" else "linear")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out.with_suffix(".png"), dpi=110)
    lines = ["| run | tag | first | 25% | 50% | 75% | last (step) |", "|---|---|---:|---:|---:|---:|---:|"]
    for label, c in data.items():
        for tag in tags:
            v = c[tag]
            if not v:
                continue
            at = [v[min(len(v) - 1, int(q * (len(v) - 1)))][1] for q in (0, 0.25, 0.5, 0.75)]
            lines.append(
                f"| {label} | {tag} | " + " | ".join(f"{x:.4g}" for x in at) + f" | {v[-1][1]:.4g} ({v[-1][0]}) |"
            )
    if args.tail:
        lines += ["", f"Over the last {args.tail} values:", ""]
        lines += ["| run | tag | least | median | largest |", "|---|---|---:|---:|---:|"]
        for label, c in data.items():
            for tag in tags:
                last = [x for _, x in c[tag][-args.tail :]]
                if last:
                    lines.append(
                        f"| {label} | {tag} | {min(last):.4g} | {statistics.median(last):.4g} | {max(last):.4g} |"
                    )
    text = (
        "# Stage 1 curves\n\n"
        f"![curves]({args.out.with_suffix('.png').name})\n\n" + "\n".join(lines) + "\n\n"
        f"Command: `python {' '.join(sys.argv)}`.\n"
    )
    args.out.with_suffix(".md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
