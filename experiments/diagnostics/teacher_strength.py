"""The teacher's strength as a controlled variable: per world model, how well its tokens tell scenes apart,
how well WALT's trajectories retrieve their own scene, and WALT's paired difference to raw waypoints.

    python experiments/diagnostics/teacher_strength.py LABEL=SWEEP_DIR [LABEL=SWEEP_DIR ...] \
        [--split val] [--scenes 1000] [--bootstrap 2000] [--out experiments/results/teacher_strength.md]

Each SWEEP_DIR holds the raw and walt runs of one world model (``experiments/grid/teacher_strength.sh``
writes one per world model: ``walt-train -m seed=0,1,2 experiment=raw,walt world_model=...``), or their
``walt-report --archive`` copies. Per world model:

- the teacher's discriminability (``walt.analysis.teacher.store_discriminability``: the first ``--scenes``
  scenes of ``--split``, as stored and centred by the train split's per-position mean);
- trajectory -> scene retrieval over the whole ``--split`` (``walt.models.alignment.retrieval_accuracy``)
  with each walt run's own projector and teacher, mean over seeds;
- walt - raw, paired per seed and scene (``walt.cli.report.paired_difference``: a 95% interval from a
  bootstrap over logs) for PDMS, EPDMS and EC.

The store-dependent numbers (the first two) are kept in ``<out>.json`` by token-store and tokenizer hash
and reused from there when the store is gone (archived runs). A second table pairs each world model's
walt - raw with the first one's (``walt.cli.report.difference_of_differences``): does walt gain on raw as the
teacher changes? A figure ``<out>.png`` plots Δ PDMS and Δ EC against the teacher's retrieval top-1.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from walt.cli.report import (  # noqa: E402
    _latest_per_key,
    difference_of_differences,
    find_results,
    paired_difference,
)
from walt.experiments import BASELINE  # noqa: E402
from walt.utils.machine import provenance  # noqa: E402

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "results" / "teacher_strength.md"
VARIANT = "walt"
COLUMNS = (("v1_pdms", "PDMS"), ("v2_epdms", "EPDMS"), ("v2_ec", "EC"))


def teacher_row(run, split: str, scenes: int) -> dict:
    """The discriminability of the run's token store (stored and centred)."""
    from walt.analysis.teacher import store_discriminability
    from walt.data.token_store import TokenStore

    store = TokenStore(run.entry("tokens").path)
    return store_discriminability(store, split, "train", scenes or None)


def retrieval_row(run, split: str) -> dict:
    """Retrieval of a walt run's tokenizer over ``split``, with its projector and teacher."""
    import torch
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from walt.models.alignment import AlignmentTerm, retrieval_accuracy
    from walt.models.terms import find_term
    from walt.stages.data import only_splits
    from walt.tasks.base import load_task

    cfg = OmegaConf.create(run["config"])
    dm = instantiate(cfg.data, splits=only_splits(cfg, split), progress=False)
    dm.setup()
    data = dm.dataset(split)
    batch = data.__getitems__(list(range(len(data))))
    task = load_task(run.entry("tokenizer").checkpoint, map_location="cpu")
    align = find_term(task.objective, AlignmentTerm).alignment
    with torch.no_grad():
        z_sem, _ = task.tokenizer.encode(batch["trajectory"])
        acc = retrieval_accuracy(align.student(z_sem), align.teacher(batch["wm_tokens"]), batch["log_idx"])
    return acc | {"scenes": len(data)}


def cached(cache: dict, key: str, compute) -> dict:
    if key not in cache:
        cache[key] = compute()
    return cache[key]


def world_model_summary(label: str, sweep: Path, cache: dict, args) -> dict:
    runs = _latest_per_key(find_results(sweep))
    walt = [r for (e, _), r in sorted(runs.items()) if e == VARIANT]
    raw = [r for (e, _), r in sorted(runs.items()) if e == BASELINE]
    if not walt or not raw:
        raise SystemExit(f"{sweep}: needs {VARIANT} and {BASELINE} runs (found {sorted({e for e, _ in runs})})")
    tokens_hash = walt[0]["stage_hashes"]["tokens"]
    key = f"tokens/{tokens_hash}/{args.split}/{args.scenes}"
    teacher = cached(cache, key, lambda: teacher_row(walt[0], args.split, args.scenes))
    retrieval = [
        cached(
            cache, f"tokenizer/{r['stage_hashes']['tokenizer']}/{args.split}", lambda r=r: retrieval_row(r, args.split)
        )
        for r in walt
    ]
    diffs = {name: paired_difference(runs, VARIANT, col, args.bootstrap, 0, BASELINE) for col, name in COLUMNS}
    return {
        "label": label,
        "world_model": walt[0]["stage_hashes"].get("world_model", "–"),
        "tokens": tokens_hash,
        "teacher": teacher,
        "retrieval_top1": float(np.mean([x["top1"] for x in retrieval])),
        "retrieval_top1_other_logs": float(np.mean([x["top1_other_logs"] for x in retrieval])),
        "retrieval_scenes": retrieval[0]["scenes"],
        "pdms": {e: float(np.mean([r["pdms"]["pdms"] for r in rs])) for e, rs in ((BASELINE, raw), (VARIANT, walt))},
        "diffs": diffs,
        "seeds": sorted({r.seed for r in walt} & {r.seed for r in raw}),
        "runs": runs,
    }


def figure(rows: list[dict], out: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
    for ax, name in zip(axes, ("PDMS", "EC"), strict=True):
        for row in rows:
            d = row["diffs"][name]
            if d is None:
                continue
            x, (mean, lo, hi) = 100 * row["retrieval_top1"], (100 * v for v in d[:3])
            ax.errorbar([x], [mean], yerr=[[mean - lo], [hi - mean]], fmt="o", capsize=3, label=row["label"])
            ax.annotate(row["label"], (x, mean), textcoords="offset points", xytext=(5, 5), fontsize=7)
        ax.axhline(0, color="grey", lw=0.7)
        ax.set_xlabel("teacher: trajectory -> scene retrieval top-1 (%)", fontsize=8)
        ax.set_ylabel(f"Δ {name} (walt − raw, points)", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"), dpi=100)
    plt.close(fig)


def interval(d) -> str:
    """A (mean, lo, hi, ...) difference as points with its 95% interval; a dash without pairs."""
    return f"{100 * d[0]:+.2f} [{100 * d[1]:+.2f}, {100 * d[2]:+.2f}]" if d else "–"


def table(rows: list[dict]) -> list[str]:
    lines = [
        "| world model | seeds | mean pairwise cos (stored) | scene-specific energy (stored) | "
        "scene-specific energy (centred) | retrieval top-1 (%) | top-1, other logs (%) | raw PDMS | walt PDMS | "
        "Δ PDMS [95% CI] | Δ EPDMS [95% CI] | Δ EC [95% CI] |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---|---|",
    ]
    for r in rows:
        cells = [interval(r["diffs"][name]) for _, name in COLUMNS]
        lines.append(
            f"| {r['label']} | {len(r['seeds'])} | {r['teacher']['stored']['mean_pairwise_cosine']:.3f} | "
            f"{r['teacher']['stored']['scene_specific_energy']:.3f} | "
            f"{r['teacher']['centred']['scene_specific_energy']:.3f} | {100 * r['retrieval_top1']:.1f} | "
            f"{100 * r['retrieval_top1_other_logs']:.1f} | {100 * r['pdms'][BASELINE]:.1f} | "
            f"{100 * r['pdms'][VARIANT]:.1f} | " + " | ".join(cells) + " |"
        )
    return lines


def change_table(rows: list[dict], n_boot: int) -> list[str]:
    """How walt - raw changes from the first world model to each other one, paired over the (seed, scene)
    pairs both have (``walt.cli.report.difference_of_differences``)."""
    ref = rows[0]
    lines = [
        f"Change of walt − raw from `{ref['label']}` to each other world model: the mean over the (seed, scene) "
        "pairs both have of (walt − raw on the row's world model) − (walt − raw on the first), in points, with "
        "a 95% interval from the same bootstrap over logs. Positive: walt gains on raw.",
        "",
        "| world model | from | seeds | retrieval top-1 (%) | Δ PDMS change [95% CI] | Δ EPDMS change [95% CI] | "
        "Δ EC change [95% CI] |",
        "|---|---|---:|---:|---|---|---|",
    ]
    for r in rows[1:]:
        ds = [
            difference_of_differences(r["runs"], ref["runs"], VARIANT, col, n_boot, 0, BASELINE) for col, _ in COLUMNS
        ]
        cells = [interval(d) for d in ds]
        seeds = next((d[3] for d in ds if d), 0)
        lines.append(
            f"| {r['label']} | {ref['label']} | {seeds} | {100 * ref['retrieval_top1']:.1f} → "
            f"{100 * r['retrieval_top1']:.1f} | " + " | ".join(cells) + " |"
        )
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweeps", nargs="+", help="LABEL=SWEEP_DIR: the raw and walt runs of one world model")
    ap.add_argument("--split", default="val")
    ap.add_argument("--scenes", type=int, default=1000, help="the teacher's discriminability: the first N scenes")
    ap.add_argument("--bootstrap", type=int, default=2000)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args()
    started = time.perf_counter()
    cache_path = args.out.with_suffix(".json")
    cache = json.loads(cache_path.read_text()) if cache_path.is_file() else {}
    rows = []
    for item in args.sweeps:
        label, _, sweep = item.partition("=")
        rows.append(world_model_summary(label, Path(sweep), cache, args))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cache_path.write_text(json.dumps(cache, indent=1, sort_keys=True) + "\n")
    figure(rows, args.out)
    n, shown = rows[0]["retrieval_scenes"], rows[0]["teacher"]["stored"]["scenes"]
    lines = [
        "# The teacher's strength: walt against raw waypoints on the tokens of world models of different strength",
        "",
        f"![Δ against retrieval]({args.out.with_suffix('.png').name})",
        "",
        f"Teacher: the world model's tokens of the first {shown} {args.split} scenes (mean pairwise cosine of the "
        "scenes' mean L2-normalised tokens, as stored; the scene-specific share of their energy, as stored and "
        "centred by the train split's per-position mean). Retrieval: walt's trajectories of all "
        f"{n} {args.split} scenes against their teachers (chance {100 / n:.2f}%), each run's own projector, mean "
        "over seeds. Δ: walt − raw, mean "
        "over (seed, scene) pairs, in points, with a 95% interval from a bootstrap over logs.",
        "",
        *table(rows),
        "",
    ]
    if len(rows) > 1:
        lines += [*change_table(rows, args.bootstrap), ""]
    lines += provenance("experiments/diagnostics/teacher_strength.py", sys.argv[1:], time.perf_counter() - started)
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
