"""The latent ceiling: a split's human trajectories encoded and decoded by each tokenizer, scored.

    python experiments/diagnostics/latent_ceiling.py --tokenizer LABEL=PATH [--tokenizer LABEL=PATH ...] \
        [--experiment 'NAME [key=value ...]' ...] [--seeds 0,1,2] [--split test] [--walt-home DIR] \
        [--workers 1] [--out experiments/results/latent_ceiling.md] [key=value ...]

``PATH`` is a tokenizer export (``tokenizer.pt``) or a tokenizer store entry holding one
(``<store>/tokenizer/<hash>``); ``LABEL=`` is optional (default: the entry's hash). ``--experiment
NAME`` adds the tokenizer that walt-train's config names for that experiment (``experiment=NAME``
and the overrides), if it is trained. The scored scenes and their PDM-Closed references are those of
the eval stage for ``--split`` in the store under ``--walt-home`` (default ``$WALT_HOME``, else
``./walt-outputs``); trailing ``key=value`` arguments are walt-train overrides (e.g. ``scale=tiny``).
The human is scored in the same run, and the targets table says, per experiment over its seeds,
whether the round trip costs nothing (``walt.analysis.ceiling.CeilingTargets``: PDMS within 0.5 and
EC within 5 points of the human's, ADE at most 0.05 m). Logic: ``walt.analysis.ceiling``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from walt.analysis.ceiling import HUMAN, CeilingTargets, human_plans, kinematic_errors, latent_ceiling, round_trip
from walt.eval.score import TABLE_COLUMNS
from walt.models.tokenizer import load_tokenizer
from walt.utils.machine import provenance

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "results" / "latent_ceiling.md"
EXPORT = "tokenizer.pt"


def compose_config(home: Path, split: str, overrides: list[str]):
    from hydra import compose, initialize_config_dir

    from walt._conf import config_dir

    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        return compose("train", overrides=[f"paths.root={home}", f"eval.split={split}", *overrides])


def resolve_tokenizer(spec: str) -> tuple[str, Path]:
    """``LABEL=PATH`` or ``PATH`` -> (label, the tokenizer export's path)."""
    label, _, path = spec.partition("=") if "=" in spec.split("/")[0] else ("", "", spec)
    path = Path(path).expanduser()
    file = path / EXPORT if path.is_dir() else path
    if not file.is_file():
        raise SystemExit(f"--tokenizer {spec}: no tokenizer export at {file}")
    return label or file.parent.name, file


def experiment_tokenizer(
    home: Path, split: str, spec: str, overrides: list[str], seed: int | None = None
) -> tuple[str, Path]:
    """``NAME [key=value ...]`` (at ``seed``) -> (its label, the export of the tokenizer its config names)."""
    from walt.stages.tokenizer import tokenizer_entry

    name, *own = spec.split()
    if any(o.startswith("seed=") for o in own):
        seed = None  # a spec that names its own seed is taken at that seed only
    seeded = [] if seed is None else [f"seed={seed}"]
    label = spec if seed is None else f"{spec} seed {seed}"
    cfg = compose_config(home, split, [f"experiment={name}", *overrides, *own, *seeded])
    if not cfg.tokenizer.objective:
        raise SystemExit(f"--experiment {name}: this experiment trains no tokenizer")
    entry = tokenizer_entry(cfg.paths.store, cfg)
    if not entry.export.is_file():
        given = " ".join([f"experiment={name}", *own, *seeded])
        raise SystemExit(
            f"--experiment {spec}: its tokenizer {entry.path} is not trained (walt-train {given} "
            "stage=tokenizer), or pass its export with --tokenizer"
        )
    return label, entry.export


def source_note(file: Path) -> str:
    """What the store entry's manifest says about the tokenizer: objective, hash and its val ADE."""
    manifest, metrics = file.parent / "stage.json", file.parent / "metrics.json"
    if not manifest.is_file():
        return f"`{file}`"
    m = json.loads(manifest.read_text())
    cfg = m.get("config", {}).get("tokenizer", {})
    note = f"`{file}` (tokenizer entry {m.get('hash')}, objective {cfg.get('objective')}"
    align = cfg.get("terms", {}).get("align", {})
    if align.get("lambda_align") is not None:
        note += f", lambda_align {align['lambda_align']}"
    if metrics.is_file():
        val = json.loads(metrics.read_text()).get("metrics", {})
        if "val/ade" in val:
            note += f", val ADE {float(val['val/ade']):.3f} m"
    return note + ")"


def score_table(results) -> list[str]:
    head = ["plans"] + [f"{c.upper()} ({v})" for v, cols in TABLE_COLUMNS.items() for c in cols]
    lines = ["| " + " | ".join(head) + " |", "|---" + "|---:" * (len(head) - 1) + "|"]
    for label, r in results.items():
        cells = [label] + [f"{100 * r.summary[f'{v}_{c}']:.1f}" for v, cols in TABLE_COLUMNS.items() for c in cols]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def error_table(results) -> list[str]:
    lines = [
        "| plans | ADE (m) | FDE (m) | speed RMS (m/s) | acceleration RMS (m/s²) | yaw-rate RMS (rad/s) "
        "| EC lost vs human (%) | EC gained vs human (%) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for label, r in results.items():
        e = r.mean_errors
        cells = [label] + [f"{e[k]:.4f}" for k in ("ade", "fde", "speed_rms", "acceleration_rms", "yaw_rate_rms")]
        cells += [f"{100 * r.summary[k]:.1f}" for k in ("ec_lost", "ec_gained")]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def branch_table(results, tokenizers: dict, target: np.ndarray) -> list[str]:
    """The round trip's ADE and FDE with z_A (``results``' own), with z_rec alone (z_sem zeroed, as semantic
    masking does in training) and with z_sem alone: how much of the geometry each branch carries."""
    lines = [
        "| tokenizer | ADE z_A (m) | ADE z_rec alone (m) | ADE z_sem alone (m) | FDE z_A (m) | FDE z_rec alone (m) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for label, tok in tokenizers.items():
        rec, sem = (kinematic_errors(round_trip(tok, target, branches=b), target) for b in ("rec", "sem"))
        both = results[label].mean_errors
        values = (both["ade"], np.mean(rec["ade"]), np.mean(sem["ade"]), both["fde"], np.mean(rec["fde"]))
        lines.append("| " + " | ".join([label, *(f"{float(v):.4f}" for v in values)]) + " |")
    return lines


def group_of(label: str) -> str:
    """``NAME ... seed S`` -> ``NAME ...``: the rows one experiment gives at several seeds."""
    head, sep, seed = label.rpartition(" seed ")
    return head if sep and seed.isdigit() else label


def target_table(results, targets: CeilingTargets) -> list[str]:
    """Per experiment (its seeds pooled): PDMS, EC and ADE as mean [min, max], and the seeds meeting each target."""
    groups: dict[str, list] = {}
    for label, r in results.items():
        if label != HUMAN:
            groups.setdefault(group_of(label), []).append(r)
    human = results[HUMAN]
    lines = [
        "| tokenizer | seeds | PDMS | EC | ADE (m) | PDMS target | EC target | ADE target |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]

    def spread(values, scale, digits):
        v = [scale * x for x in values]
        return f"{sum(v) / len(v):.{digits}f} [{min(v):.{digits}f}, {max(v):.{digits}f}]"

    for name, rs in groups.items():
        met = [targets.check(r, human) for r in rs]
        cells = [
            name,
            str(len(rs)),
            spread([r.summary["v1_pdms"] for r in rs], 100, 1),
            spread([r.summary["v2_ec"] for r in rs], 100, 1),
            spread([r.mean_errors["ade"] for r in rs], 1, 3),
            *(f"{sum(m[k] for m in met)}/{len(rs)}" for k in ("pdms", "ec", "ade")),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tokenizer", action="append", default=[], metavar="[LABEL=]PATH")
    ap.add_argument("--experiment", action="append", default=[], metavar="'NAME [key=value ...]'")
    ap.add_argument("--seeds", default=None, help="each --experiment at these seeds (comma-separated)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--walt-home", type=Path, default=Path(os.environ.get("WALT_HOME", "walt-outputs")))
    ap.add_argument("--workers", type=int, default=1, help="scorer processes (1: in this process)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads of this process")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("overrides", nargs="*", metavar="key=value", help="walt-train config overrides")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    home = args.walt_home.expanduser().resolve()
    specs = [resolve_tokenizer(s) for s in args.tokenizer]
    seeds = [None] if args.seeds is None else [int(x) for x in args.seeds.split(",")]
    picked = [experiment_tokenizer(home, args.split, n, args.overrides, s) for n in args.experiment for s in seeds]
    specs += list(dict(picked).items())  # a spec with its own seed= comes once
    if not specs:
        ap.error("give at least one --tokenizer or --experiment")
    labels = [label for label, _ in specs]
    if len(set(labels)) != len(labels) or HUMAN in labels:
        ap.error(f"tokenizer labels must be distinct and not {HUMAN!r}: {labels}")

    from walt.eval.split import metric_cache_paths
    from walt.stages.reference import load_references, reference_entry, split_metric_cache

    cfg = compose_config(home, args.split, args.overrides)
    caches = split_metric_cache(cfg)
    paths, references = metric_cache_paths(caches), load_references(cfg)
    tokenizers = {label: load_tokenizer(file) for label, file in specs}
    started = time.perf_counter()
    results = latent_ceiling(tokenizers, paths, references, workers=args.workers, progress=not args.no_progress)
    seconds = time.perf_counter() - started

    human = results[HUMAN].summary
    targets = CeilingTargets()
    lines = [
        f"# The latent ceiling on `{args.split}`: {human['scenes']} scenes, {human['v2_ec_scenes']} with an EC pair",
        "",
        *provenance(
            "experiments/diagnostics/latent_ceiling.py",
            argv if argv is not None else sys.argv[1:],
            seconds,
            **{"scorer workers": args.workers, "torch threads": args.threads},
        ),
        "",
        "Each tokenizer's row: the logged human trajectory of every scene encoded (z_A = [z_sem; z_rec], no "
        "semantic masking) and decoded, scored as a plan by the eval stage's scorer "
        "(`walt.eval.split.score_split`, PDMS v1.1 and EPDMS v2 with the human filter); `human`: the logged "
        "trajectories themselves (the eval stage's `human` baseline).",
        "",
        f"- scenes: `{caches}`; PDM-Closed references: `{reference_entry(cfg).path}`",
        *[f"- `{label}`: {source_note(file)}" for label, file in specs],
        "",
        "Scores (%; EC over the scenes with a previous scene 0.5 s earlier in their log):",
        "",
        *score_table(results),
        "",
        "Round trip against the human trajectory, means over scenes of per-scene values: ADE / FDE of the xy "
        "waypoints; speed, acceleration and yaw-rate errors, RMS over the frames of finite differences of the "
        "poses at dt = 0.5 s with the current pose (0, 0, 0) as the first point (8 speeds, 7 accelerations, "
        "8 yaw rates). EC lost / gained: share of the scenes with an EC pair whose EC is 1 for the human and "
        "0 for the round trip / the reverse.",
        "",
        *error_table(results),
        "",
        f"Targets, a round trip that costs the planner nothing: PDMS within {100 * targets.pdms_gap:g} and EC "
        f"within {100 * targets.ec_gap:g} points of the human's ({100 * human['v1_pdms']:.1f}, "
        f"{100 * human['v2_ec']:.1f}), ADE at most {targets.max_ade:g} m; mean [min, max] over each "
        "tokenizer's seeds, and how many of its seeds meet each target:",
        "",
        *target_table(results, targets),
        "",
        "Which branch carries the geometry: the same round trips decoded from z_A, from z_rec alone (z_sem "
        "zeroed, as the paper's semantic masking does to half of Stage 1's samples) and from z_sem alone:",
        "",
        *branch_table(results, tokenizers, np.stack(list(human_plans(paths).values()))),
        "",
    ]
    text = "\n".join(lines)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
