"""``walt-analyze <run or sweep dir>``: the analysis figures (PNG, TensorBoard, a markdown summary)
of one run or a sweep, from its ``results.json`` files and the stage store: the representation
analysis (the paper's Fig. 4) of raw waypoints and every tokenizer's z_sem present in the runs
(ae, jepa, walt) on the same test samples, qualitative plans and WALT's correspondence maps.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from walt.analysis.representation import figure
from walt.cli.app import one_line_errors
from walt.data.behavior import BEHAVIOR_CLASSES
from walt.experiments import EXPERIMENTS, OBJECTIVES
from walt.stages.results import RunResult, read_results
from walt.utils.io import atomic_write_json, atomic_write_text
from walt.utils.keyed_random import KeyedRandom


def test_samples(config: dict, n: int, seed: int = 0) -> dict:
    """Up to ``n`` test scenes (the same keyed choice for every representation): trajectories and labels."""
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    data = OmegaConf.create(config["data"])
    dm = instantiate(data, token_store=None, token_store_hash=None, shuffle_tokens=False, progress=False)
    dm.setup()
    test = dm.dataset("test")
    arrays = test.index.arrays
    keep = np.flatnonzero(arrays["behavior"] >= 0)  # the six classes; `other` left out
    if len(keep) > n:
        order = np.argsort(KeyedRandom(seed, "analysis").uniform(0, keep).numpy())
        keep = np.sort(keep[order[:n]])
    return {
        "trajectory": arrays["trajectory"][keep],
        "behavior": arrays["behavior"][keep].astype(int),
        "scene_token": [test.index.tokens[i] for i in keep],
    }


def representation_analysis(root: Path, n: int = 1000, seed: int = 0) -> dict:
    """Writes ``<root>/analysis/representation.png``, ``.json`` and ``.md``; returns the statistics."""
    import torch

    from walt.models.tokenizer import load_tokenizer

    runs = read_results(root)
    config = runs[0]["config"]
    samples = test_samples(config, n, seed)
    reps = {"raw waypoints": (samples["trajectory"], samples["behavior"])}
    for variant in sorted(OBJECTIVES, key=EXPERIMENTS.index):  # the tokenizers' own experiments (ae, jepa, walt)
        run = next((r for r in runs if r.experiment == variant and r.has("tokenizer")), None)
        if run is None:
            continue
        tok = load_tokenizer(run.entry("tokenizer").export)
        with torch.no_grad():
            z_sem, _ = tok.encode(torch.from_numpy(samples["trajectory"]).float())
        reps[f"{variant} z_sem"] = (z_sem.numpy(), samples["behavior"])
    fig, stats = figure(reps, BEHAVIOR_CLASSES, seed)
    out = Path(root) / "analysis"
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "representation.png", dpi=80)
    summary = {name: s.summary() for name, s in stats.items()} | {"samples": len(samples["scene_token"])}
    atomic_write_json(out / "representation.json", summary)
    lines = [
        f"# Trajectory representations on {len(samples['scene_token'])} test scenes",
        "",
        "![representations](representation.png)",
        "",
        "| representation | within-class | between-class | separation |",
        "|---|---:|---:|---:|",
    ]
    lines += [
        f"| {name} | {s.within_mean:.3f} | {s.between_mean:.3f} | {s.separation:.3f} |" for name, s in stats.items()
    ]
    atomic_write_text(out / "representation.md", "\n".join(lines) + "\n")
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(str(out / "tb")) as writer:
        writer.add_figure("analysis/representation", fig)
    return summary


def _test_data(config: dict):
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    dm = instantiate(OmegaConf.create(config["data"]), shuffle_tokens=False, progress=False)
    dm.setup()
    return dm.dataset("test")


def needs_embedded(config: dict) -> str | None:
    """Why the plan figures cannot be drawn for a run of ``config`` (``None`` when they can): they draw
    each scene on the embedded world model's BEV raster, which real logs and external world models lack."""
    world, world_model = config["world"]["kind"], config["world_model"]["kind"]
    if world == "embedded" and world_model == "embedded":
        return None
    return (
        f"the qualitative plans and correspondence maps draw the embedded world model's BEV rasters, which a run "
        f"with world.kind={world}, world_model.kind={world_model} does not have; the representation analysis "
        "is written"
    )


def plan_figures(root: Path, sample_seeds=(0, 1, 2)) -> dict:
    """Qualitative plans of every variant (several sample seeds) vs. the ground truth on the BEV for
    braking / straight / turn / curve test scenes, and the WALT correspondence maps of the same scenes.
    Writes ``<root>/analysis/plans.png`` (and ``correspondence.png`` when a walt run is present)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch
    from omegaconf import OmegaConf

    from walt.analysis.correspondence import CASES, bev_image, correspondence, draw_case, pick_cases, token_grid
    from walt.models.alignment import AlignmentTerm
    from walt.models.terms import find_term
    from walt.stages.world_model import bev_entry
    from walt.tasks.base import load_task
    from walt.world_model.bev import Grid
    from walt.world_model.bev_cache import BevArrays

    runs = read_results(root)
    config = runs[0]["config"]
    if unavailable := needs_embedded(config):
        return {"skipped": unavailable, "cases": {}}
    store = runs[0].store
    test = _test_data(config)
    a = test.index.arrays
    cases = pick_cases(a["behavior"], a["braking"], a["curve"])
    found = [c for c in CASES if c in cases]
    idx = [cases[c] for c in found]
    batch = test.__getitems__(idx)
    bev = BevArrays(bev_entry(str(store.root), OmegaConf.create(config)).path, "test")
    images = [bev_image(BevArrays.unpack(bev.history[i])) for i in idx]
    raster = Grid(**config["world_model"]["grid"])
    variants: dict[str, RunResult] = {}
    for r in runs:  # one run per experiment (the first found)
        if r.experiment and r.has("planner") and r.experiment not in variants:
            variants[r.experiment] = r
    names = [n for n in EXPERIMENTS if n in variants]
    out = Path(root) / "analysis"
    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(len(names), len(idx), figsize=(2.6 * len(idx), 2.8 * len(names)), squeeze=False)
    walt_maps = None
    for row, name in enumerate(names):
        task = load_task(variants[name].entry("planner").checkpoint, map_location="cpu").eval()
        plans = [task.plan(batch, sample_seed=s).numpy() for s in sample_seeds]
        for col, i in enumerate(idx):
            draw_case(axes[row, col], images[col], None, a["trajectory"][i], [p[col] for p in plans], raster)
            axes[row, col].set_title(f"{name}: {found[col]}", fontsize=8)
        if name == "walt" and variants[name].has("tokenizer"):
            tok_ckpt = variants[name].entry("tokenizer").checkpoint
            align = find_term(load_task(tok_ckpt, map_location="cpu").objective, AlignmentTerm).alignment
            with torch.no_grad():
                z = task.sample(batch, sample_seed=sample_seeds[0]) * task.target.std + task.target.mean  # z_A
                sem = z[..., : task.target.tokenizer.cfg.sem_channels]
                values = correspondence(align.projector(sem), batch["wm_tokens"]).numpy()
            walt_maps = token_grid(values, test.token_source.grid if test.token_source else (8, 8))
    axes[0, 0].legend(fontsize=6, loc="lower left")
    fig.tight_layout()
    fig.savefig(out / "plans.png", dpi=70)
    figures = {"analysis/plans": fig}
    written = {"plans": str(out / "plans.png"), "cases": {c: test.index.tokens[cases[c]] for c in cases}}
    if walt_maps is not None:
        fig2, axes2 = plt.subplots(1, len(idx), figsize=(2.8 * len(idx), 3.0), squeeze=False)
        for col, i in enumerate(idx):
            draw_case(axes2[0, col], images[col], walt_maps[col], a["trajectory"][i], [], raster)
            axes2[0, col].set_title(f"walt: {found[col]}", fontsize=9)
        fig2.tight_layout()
        fig2.savefig(out / "correspondence.png", dpi=70)
        written["correspondence"] = str(out / "correspondence.png")
        figures["analysis/correspondence"] = fig2
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(str(out / "tb")) as writer:
        for tag, f in figures.items():
            writer.add_figure(tag, f)
    return written


def write_summary(root: Path, written: dict) -> Path:
    """``<root>/analysis/README.md`` linking every figure, with the representation numbers."""
    out = Path(root) / "analysis"
    lines = ["# Analysis", "", (out / "representation.md").read_text().split("\n", 1)[1].strip(), ""]
    if "skipped" in written:
        lines += ["## Qualitative plans", "", f"Not drawn: {written['skipped']}.", ""]
    else:
        lines += ["## Qualitative plans (green: ground truth, red: 3 sampled plans)", "", "![plans](plans.png)", ""]
        lines += ["Scenes: " + ", ".join(f"{c} `{t}`" for c, t in written["cases"].items()), ""]
    if "correspondence" in written:
        lines += ["## WALT correspondence maps", "", "![correspondence](correspondence.png)", ""]
    lines += ["TensorBoard: `tensorboard --logdir " + str(out / "tb") + "`", ""]
    atomic_write_text(out / "README.md", "\n".join(lines))
    return out / "README.md"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", help="a run folder or a sweep folder (with results.json files below it)")
    parser.add_argument("--samples", type=int, default=1000, help="test scenes for the representation analysis")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    with one_line_errors("walt-analyze"):
        analyze(Path(args.root), args.samples, args.seed)


def analyze(root: Path, samples: int, seed: int) -> None:
    summary = representation_analysis(root, samples, seed)
    for name, s in summary.items():
        if isinstance(s, dict):
            print(
                f"{name:>16}: within {s['within_mean']:.3f}, between {s['between_mean']:.3f}, "
                f"separation {s['separation']:.3f}"
            )
    written = plan_figures(root)
    if "skipped" in written:
        print(f"plans: not drawn: {written['skipped']}")
    else:
        print("cases:", ", ".join(f"{c} {t}" for c, t in written["cases"].items()))
    print(f"written to {write_summary(root, written)}")


if __name__ == "__main__":
    main()
