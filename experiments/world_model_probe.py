"""Probe the frozen world model's tokens: ego status + command, + tokens, + tokens of a random encoder.

    walt-synth && walt-train stage=world_model && walt-cache      # the default embedded world model
    python experiments/world_model_probe.py [overrides ...]        # same Hydra overrides as walt-train

Trains each probe on the train split and scores it on val (see walt.world_model.probe), three
seeds each, and writes experiments/results/world_model_probe.md.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from walt._conf import config_dir
from walt.stages.tokens import tokens_entry
from walt.stages.world_model import bev_entry, model_config, privileged, world_model_entry
from walt.utils.machine import describe
from walt.world_model.bev_cache import BevArrays
from walt.world_model.model import BevEncoder, WorldModelConfig
from walt.world_model.probe import probe_data, train_probe


def _random_tokens(cfg, bev: BevArrays, seed: int, batch: int = 256) -> np.ndarray:
    """The tokens of the configured encoder at its random initialisation (the same inputs)."""
    torch.manual_seed(seed)
    fields = {k: v for k, v in model_config(cfg).items() if k != "_target_"}
    encoder = BevEncoder(WorldModelConfig(**fields)).eval()
    layers, out = privileged(cfg), []
    with torch.inference_mode():
        for lo in range(0, len(bev), batch):
            out.append(encoder(torch.from_numpy(bev.inputs(slice(lo, lo + batch), layers))).numpy())
    return np.concatenate(out).astype(np.float16)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("overrides", nargs="*")
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "world_model_probe.md"))
    args = parser.parse_args()
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose("train", overrides=list(args.overrides))
    dm = instantiate(cfg.data)
    dm.setup()
    bev_dir = bev_entry(cfg.paths.store, cfg).path
    wm = world_model_entry(cfg.paths.store, cfg)
    metrics = json.loads((wm.path / "metrics.json").read_text())
    data, started = {}, time.perf_counter()
    for split in ("train", "val"):
        ds = dm.datasets[split]
        arrays = ds.index.arrays
        trained = dm.token_source.read(dm.token_source.rows(ds.index.tokens))
        random = _random_tokens(cfg, BevArrays(bev_dir, split, ds.index.tokens), seed=123)
        data[split] = {
            "ego status + command": probe_data(arrays, None),
            "+ frozen world-model tokens": probe_data(arrays, trained),
            "+ tokens of the encoder at random init": probe_data(arrays, random),
        }
    rows = []
    for name in data["train"]:
        runs = [
            train_probe(data["train"][name], data["val"][name], epochs=args.epochs, seed=s) for s in range(args.seeds)
        ]
        stats = {k: (np.mean([r[k] for r in runs]), np.std([r[k] for r in runs])) for k in runs[0]}
        rows.append(
            f"| {name} | {stats['l2_2s'][0]:.2f} ± {stats['l2_2s'][1]:.2f} | "
            f"{stats['l2_4s'][0]:.2f} ± {stats['l2_4s'][1]:.2f} | "
            f"{100 * stats['behavior_accuracy'][0]:.1f} ± {100 * stats['behavior_accuracy'][1]:.1f} |"
        )
    n_train, n_val = len(dm.datasets["train"]), len(dm.datasets["val"])
    overrides = " ".join(args.overrides)
    table = f"""# Do the world model's tokens carry context the planner lacks?

Commands: `walt-synth && walt-train stage=world_model && walt-cache`, then
`python experiments/world_model_probe.py {overrides}` (world model {wm.hash}, tokens
{tokens_entry(cfg.paths.store, cfg).hash}).

Machine: {describe()}. World model: {metrics["parameters"]:,} parameters, best val loss
{metrics["best_val_loss"]:.4f} after {metrics["epochs"]} epochs in {metrics["train_seconds"]:.0f} s on
{metrics["train_scenes"]:,} train scenes.

Probes (an MLP; tokens enter through a shared linear map to 16 channels per token, flattened) are
trained on the {n_train:,} train scenes and scored on the {n_val:,} val scenes; mean ± std over
{args.seeds} probe seeds, {args.epochs} epochs each. Lower L2 is better; accuracy over the six
classes plus `other`.

| probe input | L2 at 2 s [m] | L2 at 4 s [m] | behaviour accuracy [%] |
|---|---:|---:|---:|
{chr(10).join(rows)}

Probe time: {time.perf_counter() - started:.0f} s.
"""
    Path(args.out).write_text(table)
    print(table)


if __name__ == "__main__":
    main()
