"""NAVSIM-format data: log I/O, scene index, splits, behaviour labels and the shared DataModule.

``WaltDataModule`` is imported on first use: it needs Lightning, which the commands that only read
logs, caches or scores (``walt-eval``, ``walt-report``, a config error at start-up) never load.
"""

from walt.data.dataset import SceneDataset, collate_scenes
from walt.data.index import SceneFilter, SceneIndex
from walt.data.splits import SplitSpec

__all__ = ["SceneDataset", "SceneFilter", "SceneIndex", "SplitSpec", "WaltDataModule", "collate_scenes"]


def __getattr__(name: str):
    if name == "WaltDataModule":
        from walt.data.datamodule import WaltDataModule

        return WaltDataModule
    raise AttributeError(f"module 'walt.data' has no attribute {name!r}")
