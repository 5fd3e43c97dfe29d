"""EC decomposition: a trained planner's scores with fresh, log-shared and zero starting noise.

    python experiments/diagnostics/ec_decomposition.py --planner PATH [--split test] [--seeds 8] \
        [--score-seeds N] [--walt-home DIR] [--workers 1] [--plans PLANS.npz] [--no-ceiling] \
        [--out experiments/results/ec_decomposition.md] [key=value ...]

``PATH`` is a planner checkpoint (``.ckpt``) or a planner store entry (``<store>/planner/<hash>``,
its ``checkpoints/last.ckpt``); ``--experiment NAME`` instead takes the planner walt-train's config
names for that experiment. The split's scenes, world-model tokens, metric caches and PDM-Closed
references come from the store under ``--walt-home`` (default ``$WALT_HOME``, else
``./walt-outputs``; trailing ``key=value``: walt-train overrides). Every seed 0 ... S-1 is planned
with fresh per-scene noise (the plan stage's) and with one noise per log, z0 = 0 once; the first
``--score-seeds`` (default all) are scored. ``--plans`` compares the fresh-noise plans of the
planner's own sample seed with a plan stage's ``plans.npz``. Unless ``--no-ceiling``, a latent
planner's tokenizer round trip of the human trajectories and the human are scored too
(``walt.analysis.ceiling``). Logic: ``walt.analysis.ec_decomposition``.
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

from walt.analysis import ec_decomposition as ecd
from walt.utils.machine import provenance

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "results" / "ec_decomposition.md"
NOISE = {
    "scene": "fresh per scene: (sample seed, scene index) (the plan stage)",
    "log": "shared by a log: (sample seed, log index)",
    "zero": "z0 = 0",
}


def compose_config(home: Path, split: str, overrides: list[str]):
    from hydra import compose, initialize_config_dir

    from walt._conf import config_dir

    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        return compose("train", overrides=[f"paths.root={home}", f"eval.split={split}", *overrides])


def resolve_planner(path: Path) -> Path:
    ckpt = path / "checkpoints" / "last.ckpt" if path.is_dir() else path
    if not ckpt.is_file():
        raise SystemExit(f"--planner {path}: no checkpoint at {ckpt}")
    return ckpt


def manifest_of(ckpt: Path) -> dict:
    """The planner store entry's stage.json next to its checkpoints (empty for a loose checkpoint)."""
    path = ckpt.parent.parent / "stage.json"
    return json.loads(path.read_text()) if ckpt.parent.name == "checkpoints" and path.is_file() else {}


def mean_std(values: list[float], scale: float = 100.0, digits: int = 1) -> str:
    v = scale * np.asarray(values, dtype=np.float64)
    if len(v) == 1:
        return f"{v[0]:.{digits}f}"
    return f"{v.mean():.{digits}f} ± {v.std(ddof=1):.{digits}f}"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    which = ap.add_mutually_exclusive_group(required=True)
    which.add_argument("--planner", type=Path)
    which.add_argument("--experiment")
    ap.add_argument("--split", default="test")
    ap.add_argument("--seeds", type=int, default=8, help="sample seeds 0 ... S-1")
    ap.add_argument("--score-seeds", type=int, default=None, help="score only the first N seeds (default all)")
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--walt-home", type=Path, default=Path(os.environ.get("WALT_HOME", "walt-outputs")))
    ap.add_argument("--workers", type=int, default=1, help="scorer processes (1: in this process)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads of this process")
    ap.add_argument("--plans", type=Path, help="a plan stage's plans.npz to compare the fresh-noise plans with")
    ap.add_argument("--no-ceiling", action="store_true")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("overrides", nargs="*", metavar="key=value", help="walt-train config overrides")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.seeds < 2:
        ap.error("--seeds must be at least 2 (the spread needs two plans per scene)")
    if args.score_seeds is not None and not 1 <= args.score_seeds <= args.seeds:
        ap.error("--score-seeds must be between 1 and --seeds")
    home = args.walt_home.expanduser().resolve()
    overrides = list(args.overrides)

    from hydra.utils import instantiate

    from walt.eval.split import metric_cache_paths
    from walt.stages.data import only_splits
    from walt.stages.reference import load_references, reference_entry, split_metric_cache
    from walt.stages.tokens import token_inputs
    from walt.tasks.base import load_task

    if args.experiment:
        from walt.stages.planner import planner_entry

        cfg = compose_config(home, args.split, [f"experiment={args.experiment}", *overrides])
        ckpt = planner_entry(cfg.paths.store, cfg).checkpoint
        if not ckpt.is_file():
            raise SystemExit(f"--experiment {args.experiment}: its planner {ckpt.parent.parent} is not trained")
        overrides = [f"experiment={args.experiment}", *overrides]
    else:
        ckpt = resolve_planner(args.planner.expanduser())
    manifest = manifest_of(ckpt)
    shuffle = manifest.get("config", {}).get("data", {}).get("shuffle_tokens")
    if shuffle is not None and not any(o.startswith("data.shuffle_tokens=") for o in overrides):
        overrides.append(f"data.shuffle_tokens={str(bool(shuffle)).lower()}")  # the blind control's test tokens
    cfg = compose_config(home, args.split, overrides)
    trained_on = manifest.get("inputs", {}).get("tokens")
    here = token_inputs(cfg, (args.split,)).get("tokens")
    if trained_on and here and trained_on != here:
        raise SystemExit(f"the planner was trained on token entry {trained_on}, this config reads {here}")

    task = load_task(ckpt, map_location="cpu")
    datamodule = instantiate(cfg.data, splits=only_splits(cfg, args.split), progress=not args.no_progress)
    datamodule.setup()
    dataset = datamodule.dataset(args.split)
    caches = split_metric_cache(cfg)
    paths, references = metric_cache_paths(caches), load_references(cfg)

    started = time.perf_counter()
    result = ecd.decompose(
        task,
        dataset,
        paths,
        references,
        seeds=range(args.seeds),
        score_seeds=args.score_seeds,
        batch_size=args.batch_size,
        workers=args.workers,
        progress=not args.no_progress,
    )
    check = ""
    if args.plans:
        from walt.eval.predictions import load_predictions

        stage = load_predictions(args.plans)
        mine = ecd.plan_split(task, dataset, "scene", task.sample_seed, args.batch_size)
        diff = max(float(np.abs(np.asarray(stage[t], dtype=np.float64) - mine[t]).max()) for t in mine)
        check = (
            f"The fresh-noise plans of the planner's sample seed ({task.sample_seed}) against `{args.plans}`: "
            f"max |difference| {diff:.3g} over {len(mine)} scenes."
        )
    ceiling = {}
    tokenizer = getattr(task.target, "tokenizer", None)
    if not args.no_ceiling and tokenizer is not None:
        from walt.analysis.ceiling import latent_ceiling

        ceiling = latent_ceiling({"latent ceiling (its tokenizer)": tokenizer}, paths, references, workers=args.workers)
    seconds = time.perf_counter() - started

    some = result["scene"]["scores"][0]
    lines = [
        f"# EC decomposition of planner `{ckpt}` on `{args.split}`",
        "",
        *provenance(
            "experiments/diagnostics/ec_decomposition.py",
            argv if argv is not None else sys.argv[1:],
            seconds,
            **{"scorer workers": args.workers, "torch threads": args.threads},
        ),
        "",
        f"- planner: `{ckpt}`"
        + (f" (planner entry {manifest.get('hash')}, target {manifest['config'].get('target')})" if manifest else "")
        + f"; {task.flow.steps} Euler steps",
        f"- scenes: {some['scenes']} ({some['v2_ec_scenes']} with an EC pair), `{caches}`; PDM-Closed references: "
        f"`{reference_entry(cfg).path}`",
        f"- starting noise z0: {'; '.join(f'`{k}` {v}' for k, v in NOISE.items())}. The `log` noise is "
        "`KeyedRandom(sample_seed, 'plan_noise').normal(0, log_idx, shape)`, `RectifiedFlow.plan_noise` with the "
        "scene's log index (its position in the split's index) in place of its scene index.",
        "",
        "Scores in % (mean ± std over the scored seeds), ADE / FDE against the logged future, and the spread "
        "over the seeds: per scene and waypoint sqrt(var x + var y) over the seeds (ddof 1), averaged over "
        "the waypoints (`spread`) or taken at the final one (`final`), then over the scenes (metres).",
        "",
        "| plans | seeds scored | PDMS | EPDMS | EC | ADE (m) | FDE (m) | spread (m) | final spread (m) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for label, r in ceiling.items():
        s = r.summary
        e = r.mean_errors
        lines.append(
            f"| {label} | – | {100 * s['v1_pdms']:.1f} | {100 * s['v2_epdms']:.1f} | {100 * s['v2_ec']:.1f} "
            f"| {e['ade']:.3f} | {e['fde']:.3f} | – | – |"
        )
    for mode, r in result.items():
        scores, ol, spread = r["scores"], r["open_loop"], r["spread"]
        sp = (f"{spread['waypoints']:.3f}", f"{spread['final']:.3f}") if spread else ("–", "–")
        lines.append(
            f"| planner, z0 `{mode}` | {len(scores)} | {mean_std([s['v1_pdms'] for s in scores])} "
            f"| {mean_std([s['v2_epdms'] for s in scores])} | {mean_std([s['v2_ec'] for s in scores])} "
            f"| {mean_std([o['ade'] for o in ol], 1, 3)} | {mean_std([o['fde'] for o in ol], 1, 3)} "
            f"| {sp[0]} | {sp[1]} |"
        )
    paired = [m for m in ("scene", "log") if m in result]
    if len(paired) == 2:
        lines += [
            "",
            "Per seed (%): the same seed's fresh and log-shared noise; Δ = log − scene.",
            "",
            "| seed | PDMS scene | PDMS log | EPDMS scene | EPDMS log | EC scene | EC log | Δ EC |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for seed, a, b in zip(
            result["scene"]["seeds"], result["scene"]["scores"], result["log"]["scores"], strict=True
        ):
            lines.append(
                f"| {seed} | {100 * a['v1_pdms']:.1f} | {100 * b['v1_pdms']:.1f} | {100 * a['v2_epdms']:.1f} "
                f"| {100 * b['v2_epdms']:.1f} | {100 * a['v2_ec']:.1f} | {100 * b['v2_ec']:.1f} "
                f"| {100 * (b['v2_ec'] - a['v2_ec']):+.1f} |"
            )
    if check:
        lines += ["", check]
    text = "\n".join(lines) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
