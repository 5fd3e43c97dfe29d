"""Random-access batch reads of world-model tokens: the token store vs. per-scene gzip pickles vs. a copy.

    python experiments/benchmarks/token_store_throughput.py [--scenes 6000] [--batch 64] [--repeats 5]

Three ways to get a batch of random scenes' (64, 128) float16 tokens, measured side by side:
the token store (memory-mapped shards), NAVSIM-style per-scene cache files
(``<log>/<token>/wm.gz``: gzip + pickle of ``{"wm_tokens": tensor}``, read with ``pickle.load`` as
navsim's ``CacheOnlyDataset`` does), and a plain numpy fancy-index copy of the same bytes from RAM
(the hardware limit). The store is read as the DataModule reads it: scene tokens are mapped to rows
once, each batch is one ``TokenStore.read(rows)``. All files are in the page cache (just written),
so this measures the read path, not the disk. Writes experiments/results/token_store_throughput.md.
"""

from __future__ import annotations

import argparse
import gzip
import pickle
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from walt.data.token_store import TokenStore
from walt.data.token_store_writer import write_token_store
from walt.utils.machine import describe


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=6000)
    parser.add_argument("--tokens", type=int, default=64)
    parser.add_argument("--width", type=int, default=128)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--batches", type=int, default=40)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--out", default=str(Path(__file__).resolve().parents[1] / "results" / "token_store_throughput.md")
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    values = rng.standard_normal((args.scenes, args.tokens, args.width)).astype(np.float16)
    names = [f"{i:016x}" for i in range(args.scenes)]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        write_token_store(
            tmp / "store",
            [(names, values)],
            ["all"],
            name="bench",
            config_hash="b",
            token_shape=(args.tokens, args.width),
        )
        write_token_store(
            tmp / "sharded",
            [(names, values)],
            ["all"],
            name="bench",
            config_hash="b",
            token_shape=(args.tokens, args.width),
            shard_rows=1024,
        )
        for i, name in enumerate(names):
            path = tmp / "cache" / f"log{i // 100:03d}" / name / "wm.gz"
            path.parent.mkdir(parents=True)
            with gzip.open(path, "wb", compresslevel=1) as f:
                pickle.dump({"wm_tokens": torch.from_numpy(values[i].copy())}, f)
        paths = [tmp / "cache" / f"log{i // 100:03d}" / n / "wm.gz" for i, n in enumerate(names)]
        store, sharded = TokenStore(tmp / "store"), TokenStore(tmp / "sharded")
        batches = [rng.choice(args.scenes, args.batch, replace=False) for _ in range(args.batches)]

        store_rows = store.rows(names)  # the DataModule maps scene tokens to rows once, at setup

        def via_store(rows):
            return store.read(store_rows[rows])

        def via_shards(rows):
            return sharded.read(store_rows[rows])

        def via_gzip(rows):
            out = []
            for r in rows:
                with gzip.open(paths[r], "rb") as f:
                    out.append(pickle.load(f)["wm_tokens"].numpy())
            return np.stack(out)

        def via_copy(rows):
            return values[rows]

        assert np.array_equal(via_store(batches[0]), via_copy(batches[0]))
        assert np.array_equal(via_shards(batches[0]), via_copy(batches[0]))
        assert np.array_equal(via_gzip(batches[0]), via_copy(batches[0]))
        rates = {name: [] for name in ("store", "shards", "gzip", "copy")}
        for _ in range(args.repeats):
            for name, fn in (("store", via_store), ("shards", via_shards), ("gzip", via_gzip), ("copy", via_copy)):
                start = time.perf_counter()
                for rows in batches:
                    fn(rows)
                rates[name].append(args.batch * args.batches / (time.perf_counter() - start))
    med = {k: statistics.median(v) for k, v in rates.items()}
    mb = args.tokens * args.width * 2 / 1e6
    rows = "\n".join(
        f"| {label} | {med[k]:,.0f} | {med[k] * mb:,.0f} | {', '.join(f'{r:,.0f}' for r in rates[k])} |"
        for k, label in (
            ("store", "token store (default shard size: 1 shard here)"),
            ("shards", f"token store in {len(sharded.manifest['shards'])} shards of 1024 rows"),
            ("gzip", "per-scene gzip pickles (NAVSIM cache style)"),
            ("copy", "numpy copy of the same bytes in RAM"),
        )
    )
    vs_gzip, vs_copy = med["store"] / med["gzip"], med["store"] / med["copy"]
    table = f"""# Token-store read throughput

Command: `python experiments/benchmarks/token_store_throughput.py --scenes {args.scenes} --batch {args.batch} \
--batches {args.batches} --repeats {args.repeats}`

Machine: {describe()}; 1 torch thread; all files in the page cache.

Random batches of {args.batch} scenes, tokens ({args.tokens}, {args.width}) float16 ({mb * 1000:.0f} KB per scene),
{args.scenes} scenes; medians of {args.repeats} repeats of {args.batches} batches.

| path | scenes/s | MB/s | runs (scenes/s) |
|---|---:|---:|---|
{rows}

Token store / gzip pickles: **{vs_gzip:,.0f}x**; token store / plain copy: **{vs_copy:.2f}**. A batch that
spans several shards costs a second copy (gather per shard, then scatter into place), hence shards of
about 1 GiB by default.
"""
    Path(args.out).write_text(table)
    print(table)


if __name__ == "__main__":
    main()
