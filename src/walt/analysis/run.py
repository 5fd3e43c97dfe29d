"""``walt-analyze``: figures for one run or a sweep, from its ``results.json`` files and the stage store.

Today: the representation analysis (the paper's Fig. 4) of raw waypoints and every tokenizer's
z_sem present in the runs (ae, jepa, walt), on the same test samples.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from walt.analysis.representation import figure
from walt.data.behavior import BEHAVIOR_CLASSES
from walt.utils.io import atomic_write_json, atomic_write_text
from walt.utils.keyed_random import KeyedRandom

TOKENIZER_VARIANTS = ("ae", "jepa", "walt")


def find_runs(root: Path) -> list[dict]:
    runs = [json.loads(p.read_text()) for p in sorted(Path(root).rglob("results.json"))]
    if not runs:
        raise FileNotFoundError(f"{root}: no results.json below it; run walt-train experiment=... first")
    return runs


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
        "token": [test.index.tokens[i] for i in keep],
    }


def representation_analysis(root: Path, n: int = 1000, seed: int = 0) -> dict:
    """Writes ``<root>/analysis/representation.png``, ``.json`` and ``.md``; returns the statistics."""
    import torch

    from walt.models.tokenizer import load_tokenizer

    runs = find_runs(root)
    config = runs[0]["config"]
    store = Path(config["paths"]["store"])
    samples = test_samples(config, n, seed)
    reps = {"raw waypoints": (samples["trajectory"], samples["behavior"])}
    for variant in TOKENIZER_VARIANTS:
        run = next((r for r in runs if r["experiment"] == variant and "tokenizer" in r["stage_hashes"]), None)
        if run is None:
            continue
        tok = load_tokenizer(store / "tokenizer" / run["stage_hashes"]["tokenizer"] / "tokenizer.pt")
        with torch.no_grad():
            z_sem, _ = tok.encode(torch.from_numpy(samples["trajectory"]).float())
        reps[f"{variant} z_sem"] = (z_sem.numpy(), samples["behavior"])
    fig, stats = figure(reps, BEHAVIOR_CLASSES, seed)
    out = Path(root) / "analysis"
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "representation.png", dpi=80)
    summary = {name: s.summary() for name, s in stats.items()} | {"samples": len(samples["token"])}
    atomic_write_json(out / "representation.json", summary)
    lines = [
        f"# Trajectory representations on {len(samples['token'])} test scenes",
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
    try:
        from torch.utils.tensorboard import SummaryWriter

        with SummaryWriter(str(out / "tb")) as writer:
            writer.add_figure("analysis/representation", fig)
    except ImportError:  # tensorboard is a dependency; only a broken install lands here
        pass
    return summary
