"""Stage 1 training curves from TensorBoard: alpha (L_WALT's logit scale), rec and L_WALT per step, for
the tokenizer runs below the given folders, as a PNG and a table of values at quarters of the run.

    python experiments/diagnostics/stage1_curves.py LABEL=RUN_FOLDER [LABEL=RUN_FOLDER ...] \
        [--tag train/alpha --tag train/rec --tag train/walt] [--out experiments/results/stage1_curves]

A RUN_FOLDER is a walt-train run (or sweep job) folder; its ``tb/tokenizer_walt/`` events are read.
Several folders joined by ``:`` are one run (an interrupted run resumed in another folder).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

TAGS = ("train/alpha", "train/rec", "train/walt")


def curves(run: Path, tags, experiment: str = "walt") -> dict[str, list[tuple[int, float]]]:
    """``{tag: [(step, value), ...]}`` from the run's ``tb/tokenizer_<experiment>/`` events."""
    files = sorted((run / "tb" / f"tokenizer_{experiment}").glob("events.out.tfevents.*"))
    if not files:
        raise FileNotFoundError(f"{run}: no tb/tokenizer_{experiment}/ events (was Stage 1 trained in this run?)")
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
    ap.add_argument("--experiment", default="walt")
    ap.add_argument("--out", type=Path, default=Path("experiments/results/stage1_curves"))
    args = ap.parse_args()
    tags = tuple(args.tag or TAGS)
    data = {}
    for item in args.runs:
        label, _, folders = item.partition("=")
        parts = [curves(Path(f), tags, args.experiment) for f in folders.split(":")]
        data[label] = {t: sorted(set().union(*(p[t] for p in parts))) for t in tags}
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
    text = (
        "# Stage 1 curves\n\n"
        f"![curves]({args.out.with_suffix('.png').name})\n\n" + "\n".join(lines) + "\n\n"
        f"Command: `python {' '.join(sys.argv)}`.\n"
    )
    args.out.with_suffix(".md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
