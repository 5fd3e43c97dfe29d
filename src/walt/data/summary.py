"""A summary of the data a run will use: scenes per split, behaviours, target ranges, problems."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from walt.data.behavior import BEHAVIOR_CLASSES, OTHER
from walt.data.splits import Split

COMMAND_NAMES = ("left", "straight", "right", "unknown")


def _range(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {}
    p1, p99 = np.percentile(values, [1, 99])
    return {
        "min": float(values.min()),
        "p1": float(p1),
        "mean": float(values.mean()),
        "p99": float(p99),
        "max": float(values.max()),
    }


def summarize_split(split: Split) -> dict[str, Any]:
    a = split.index.arrays
    reports = split.index.reports()
    per_log = np.array([e.count for e in split.index.logs], dtype=np.int64)
    behavior = a["behavior"].astype(np.int64)
    traj = a["trajectory"]
    speed = np.linalg.norm(a["ego_status"][:, 0:2], axis=1)
    command = np.argmax(a["ego_status"][:, 4:8], axis=1) if len(a["token"]) else np.zeros(0, dtype=np.int64)
    return {
        "logs_dir": split.spec.logs_dir,
        "logs": len(split.index.logs),
        "scenes": int(len(a["token"])),
        "frames": int(sum(r.n_frames for r in reports)),
        "scenes_per_log": {"min": int(per_log.min()), "median": float(np.median(per_log)), "max": int(per_log.max())}
        if len(per_log)
        else {},
        "behavior": {name: int((behavior == i).sum()) for i, name in enumerate(BEHAVIOR_CLASSES)}
        | {"other": int((behavior == OTHER).sum())},
        "tags": {"braking": int(a["braking"].sum()), "curve": int(a["curve"].sum())},
        "command": {name: int((command == i).sum()) for i, name in enumerate(COMMAND_NAMES)},
        "ranges": {
            "trajectory_x_m": _range(traj[:, :, 0]),
            "trajectory_y_m": _range(traj[:, :, 1]),
            "trajectory_heading_rad": _range(traj[:, :, 2]),
            "endpoint_distance_m": _range(np.linalg.norm(traj[:, -1, :2], axis=1)),
            "speed_mps": _range(speed),
            "acceleration_x_mps2": _range(a["ego_status"][:, 2]),
        },
        "problems": {
            "short_logs": [r.log_name for r in reports if r.short],
            "irregular_gaps": {r.log_name: r.irregular_gaps for r in reports if r.irregular_gaps},
            "irregular_scenes_kept": int(a["irregular"].sum()),
            "irregular_scenes_skipped": int(sum(r.skipped_irregular for r in reports)),
            "bad_scenes_skipped": [
                {"log": r.log_name, "token": t, "problem": p} for r in reports for t, p in r.skipped_bad
            ],
            "bad_frames_outside_scenes": int(sum(r.bad_frames_outside for r in reports)),
            "no_route_windows_dropped": int(sum(r.no_route for r in reports)),
        },
    }


def summarize(splits: Mapping[str, Split]) -> dict[str, Any]:
    return {name: summarize_split(s) for name, s in splits.items()}


def summary_markdown(summary: Mapping[str, Any]) -> str:
    names = list(summary)
    lines = ["# Data summary", "", "| | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for key in ("logs", "scenes", "frames"):
        lines.append(f"| {key} | " + " | ".join(str(summary[n][key]) for n in names) + " |")
    for cls in (*BEHAVIOR_CLASSES, "other"):
        lines.append(
            f"| {cls} | "
            + " | ".join(_count_pct(summary[n]["behavior"][cls], summary[n]["scenes"]) for n in names)
            + " |"
        )
    for tag in ("braking", "curve"):
        lines.append(
            f"| tag {tag} | "
            + " | ".join(_count_pct(summary[n]["tags"][tag], summary[n]["scenes"]) for n in names)
            + " |"
        )
    lines += [
        "",
        "## Target ranges (min / mean / max)",
        "",
        "| | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for key in summary[names[0]]["ranges"]:
        cells = []
        for n in names:
            r = summary[n]["ranges"][key]
            cells.append(f"{r['min']:.2f} / {r['mean']:.2f} / {r['max']:.2f}" if r else "-")
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    lines += ["", "## Problems found", ""]
    for n in names:
        p = summary[n]["problems"]
        lines.append(
            f"- **{n}**: {len(p['short_logs'])} short log(s); {sum(p['irregular_gaps'].values())} irregular gap(s) "
            f"in {len(p['irregular_gaps'])} log(s), {p['irregular_scenes_kept']} scene(s) kept across them, "
            f"{p['irregular_scenes_skipped']} skipped; {len(p['bad_scenes_skipped'])} bad scene(s) skipped; "
            f"{p['bad_frames_outside_scenes']} bad frame(s) outside scenes; "
            f"{p['no_route_windows_dropped']} window(s) without route dropped"
        )
        lines += [f"  - short: `{name}`" for name in p["short_logs"][:20]]
        lines += [f"  - irregular: `{log}` ({gaps} gaps)" for log, gaps in list(p["irregular_gaps"].items())[:20]]
        lines += [f"  - skipped `{b['token']}` ({b['log']}): {b['problem']}" for b in p["bad_scenes_skipped"][:20]]
    return "\n".join(lines) + "\n"


def _count_pct(count: int, total: int) -> str:
    return f"{count} ({100.0 * count / total:.1f}%)" if total else "0"


def plot_summary(splits: Mapping[str, Split], path: str | Path) -> None:
    """Behaviour histogram and 4 s endpoints per split, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(splits)
    fig, axes = plt.subplots(2, len(names), figsize=(4.2 * len(names), 7.5), squeeze=False)
    labels = (*BEHAVIOR_CLASSES, "other")
    colors = plt.get_cmap("tab10")(np.arange(len(labels)))
    for col, name in enumerate(names):
        a = splits[name].index.arrays
        b = a["behavior"].astype(np.int64)
        counts = [int((b == i).sum()) for i in range(len(BEHAVIOR_CLASSES))] + [int((b == OTHER).sum())]
        ax = axes[0, col]
        ax.barh(np.arange(len(labels)), counts, color=colors)
        ax.set_yticks(np.arange(len(labels)), labels, fontsize=8)
        ax.invert_yaxis()
        ax.set_title(f"{name}: {len(b)} scenes", fontsize=10)
        ax.set_xlabel("scenes")
        ax = axes[1, col]
        end = a["trajectory"][:, -1, :2]
        for i, _ in enumerate(labels):
            sel = b == (i if i < len(BEHAVIOR_CLASSES) else OTHER)
            ax.scatter(end[sel, 1], end[sel, 0], s=3, color=colors[i], alpha=0.6)
        ax.set_xlabel("y at 4 s [m] (left +)")
        ax.set_ylabel("x at 4 s [m]")
        ax.invert_xaxis()
        ax.set_aspect("equal", adjustable="datalim")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
