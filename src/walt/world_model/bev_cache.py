"""BEV rasters of every scene of a split, rendered once and kept bit-packed in the stage store.

``<store>/bev/<hash>/<split>_history.npy`` (N, C, H, W/8) and ``<split>_future.npy`` (N, 3*4, H, W/8)
are ``numpy.packbits`` along the last axis, in the scene index's order (row = ``scene_idx``), with
``<split>_tokens.json`` to check the alignment. Future rasters are rendered for the splits the world
model learns from (train, val) and, for a privileged world model, whose encoder sees them, for test
too. Logs are rendered by worker processes and written through a memory map into a temporary file
that is renamed when complete.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from walt.data.index import SceneIndex
from walt.data.navsim import read_log
from walt.utils.io import atomic_write_json
from walt.utils.pool import process_pool
from walt.world_model.bev import CHANNELS, FUTURE, Grid, MapLayers, Rasterizer, privileged_channels

BEV_VERSION = 1
FUTURE_SPLITS = ("train", "val")  # the splits with future rasters: the world model's targets


def _render_log(job) -> tuple[np.ndarray, np.ndarray | None]:
    log_path, map_path, currents, grid, future = job
    frames = read_log(log_path)
    raster = Rasterizer(MapLayers.load(map_path), Grid(**grid))
    hist = np.stack([np.packbits(raster.history(frames, c), axis=-1) for c in currents])
    fut = np.stack([np.packbits(raster.future(frames, c), axis=-1) for c in currents]) if future else None
    return hist, fut


def render_split(
    index: SceneIndex,
    maps_dir: str | Path,
    out_dir: str | Path,
    split: str,
    grid: Grid,
    future: bool,
    workers: int = 0,
    progress: bool = True,
) -> None:
    """Render every scene of ``index`` (whose logs have maps ``maps_dir/<log>.json``) into ``out_dir``."""
    out_dir, maps_dir = Path(out_dir), Path(maps_dir)
    n = len(index)
    c_hist, c_fut, w = len(CHANNELS), 3 * FUTURE, grid.size // 8
    paths = {"history": out_dir / f"{split}_history.npy", "future": out_dir / f"{split}_future.npy"}
    tmp = {k: p.with_suffix(".partial.npy") for k, p in paths.items()}
    hist = np.lib.format.open_memmap(tmp["history"], "w+", np.uint8, (n, c_hist, grid.size, w))
    fut = np.lib.format.open_memmap(tmp["future"], "w+", np.uint8, (n, c_fut, grid.size, w)) if future else None
    jobs, rows = [], []
    for k, entry in enumerate(index.logs):
        members = np.flatnonzero(index.arrays["log"] == k)
        jobs.append(
            (
                entry.path,
                str(maps_dir / f"{entry.name}.json"),
                index.arrays["current"][members].tolist(),
                asdict(grid),
                future,
            )
        )
        rows.append(members)
    bar = tqdm(total=n, desc=f"BEV {split}", unit="scene", disable=not progress)
    pool = process_pool(workers) if workers > 1 else None
    try:
        results = pool.map(_render_log, jobs, chunksize=8) if pool else map(_render_log, jobs)
        for members, (h, f) in zip(rows, results, strict=True):
            hist[members] = h
            if fut is not None:
                fut[members] = f
            bar.update(len(members))
    finally:
        if pool:
            pool.shutdown()
        bar.close()
    for arr in (hist, fut):
        if arr is not None:
            arr.flush()
    del hist, fut
    for k in paths:
        if future or k == "history":
            os.replace(tmp[k], paths[k])
    atomic_write_json(out_dir / f"{split}_tokens.json", index.tokens.tolist())


class BevArrays:
    """Bit-packed rasters of one split, opened as memory maps."""

    def __init__(self, root: str | Path, split: str, tokens: np.ndarray | None = None):
        root = Path(root)
        self._root, self._split = root, split
        self.history = np.load(root / f"{split}_history.npy", mmap_mode="r")
        path = root / f"{split}_future.npy"
        self.future = np.load(path, mmap_mode="r") if path.is_file() else None
        stored = json.loads((root / f"{split}_tokens.json").read_text())
        if tokens is not None and list(tokens) != stored:
            raise ValueError(f"{root}: BEV rasters of split '{split}' are not in the scene index's order")
        self.tokens = stored

    def __len__(self) -> int:
        return len(self.history)

    def __getstate__(self) -> dict:  # spawned workers reopen the memory maps instead of copying them
        return {"root": self._root, "split": self._split, "tokens": None}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["root"], state["split"], state["tokens"])

    @staticmethod
    def unpack(packed: np.ndarray) -> np.ndarray:
        """(..., W/8) uint8 bits -> (..., W) float32 in {0, 1}."""
        return np.unpackbits(packed, axis=-1).astype(np.float32)

    def inputs(self, rows, privileged: tuple[str, ...] = ()) -> np.ndarray:
        """(len(rows), C, H, W) float32: the encoder's input for these rows (any index numpy takes),
        the history raster and, for a privileged world model, the future of its ``privileged`` layers
        (``walt.world_model.bev.privileged_channels``)."""
        history = self.unpack(self.history[rows])
        if not privileged:
            return history
        if self.future is None:
            raise FileNotFoundError(
                f"{self._root}: split '{self._split}' has no future rasters, which a privileged world model "
                f"({list(privileged)}) reads as input"
            )
        future = self.unpack(self.future[rows][:, privileged_channels(privileged)])
        return np.concatenate([history, future], axis=1)


def future_splits(privileged: tuple[str, ...] = ()) -> tuple[str, ...]:
    """The splits that get future rasters: the targets', and every split's for a privileged encoder."""
    return (*FUTURE_SPLITS, "test") if privileged else FUTURE_SPLITS


def bev_key(world_hash: str, grid: Grid, future: tuple[str, ...] = FUTURE_SPLITS) -> dict:
    """The BEV entry's key. ``future`` enters it only where it differs from ``FUTURE_SPLITS``, so the
    entries made before a split could have a future keep their hash."""
    key = {"world": world_hash, "grid": asdict(grid), "version": BEV_VERSION}
    return key if tuple(future) == FUTURE_SPLITS else key | {"future": sorted(future)}
