"""Batches of BEV rasters for world-model pretraining (train split to learn, val to select)."""

from __future__ import annotations

from collections.abc import Sequence

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from walt.data.sampler import GlobalPermutationSampler, ResumableLoader, fit_progress
from walt.world_model.bev_cache import BevArrays


class BevDataset(Dataset):
    """The encoder's input (``BevArrays.inputs``: the history raster, and the future of the
    ``privileged`` layers) and the future target of every scene of a split, unpacked per batch."""

    def __init__(self, arrays: BevArrays, future: bool = True, privileged: tuple[str, ...] = ()):
        if future and arrays.future is None:
            raise ValueError("these BEV rasters have no future targets")
        self.arrays, self.future, self.privileged = arrays, future, tuple(privileged)

    def __len__(self) -> int:
        return len(self.arrays)

    def __getitems__(self, indices: Sequence[int]) -> dict[str, torch.Tensor]:
        rows = np.sort(np.asarray(indices, dtype=np.int64))  # sorted reads from the memory map
        order = np.argsort(np.argsort(np.asarray(indices)))
        batch = {
            "bev": torch.from_numpy(self.arrays.inputs(rows, self.privileged)[order]),
            "scene_idx": torch.from_numpy(rows[order]),
        }
        if self.future:
            batch["future"] = torch.from_numpy(BevArrays.unpack(self.arrays.future[rows])[order])
        return batch

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {k: v[0] for k, v in self.__getitems__([i]).items()}


def _collate(batch):
    return batch


class BevDataModule(L.LightningDataModule):
    def __init__(
        self,
        train: BevArrays,
        val: BevArrays,
        batch_size: int,
        seed: int,
        num_workers: int = 0,
        privileged: tuple[str, ...] = (),
    ):
        super().__init__()
        self.train_set, self.val_set = BevDataset(train, privileged=privileged), BevDataset(val, privileged=privileged)
        self.batch_size, self.seed, self.num_workers = int(batch_size), int(seed), int(num_workers)

    def has_split(self, split: str) -> bool:
        return split in ("train", "val")

    def dataset(self, split: str) -> BevDataset:
        """The train or val split (the interface ``walt.stages.fit`` reads, as ``WaltDataModule``'s)."""
        return {"train": self.train_set, "val": self.val_set}[split]

    def _world(self):
        trainer = getattr(self, "trainer", None)
        return (trainer.world_size, trainer.global_rank) if trainer is not None else (1, 0)

    def train_batches(self) -> int:
        """Global training batches per epoch (the last incomplete one is dropped)."""
        return len(self.train_set) // self.batch_size

    def train_dataloader(self) -> DataLoader:
        world, rank = self._world()
        if self.batch_size % world:
            raise ValueError(f"world_model.train.batch_size={self.batch_size} is not divisible by {world} ranks")
        per_rank = self.batch_size // world
        sampler = GlobalPermutationSampler(self.train_set, per_rank, world, rank, self.seed)
        return ResumableLoader(
            self.train_set,
            batch_size=per_rank,
            sampler=sampler,
            drop_last=True,
            num_workers=self.num_workers,
            collate_fn=_collate,
            progress=fit_progress(self),
        )

    def val_dataloader(self) -> DataLoader:
        return DataLoader(
            self.val_set,
            batch_size=max(self.batch_size // self._world()[0], 1),
            num_workers=self.num_workers,
            collate_fn=_collate,
        )
