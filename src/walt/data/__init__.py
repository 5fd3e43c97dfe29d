"""NAVSIM-format data: log I/O, scene index, splits, behaviour labels and the shared DataModule."""

from walt.data.datamodule import WaltDataModule
from walt.data.dataset import SceneDataset, collate_scenes
from walt.data.index import SceneFilter, SceneIndex
from walt.data.splits import SplitSpec

__all__ = ["SceneDataset", "SceneFilter", "SceneIndex", "SplitSpec", "WaltDataModule", "collate_scenes"]
