"""One global permutation per epoch, sliced contiguously per rank.

Every rank draws the same keyed permutation of the whole train set; global batch ``g`` is
``perm[g*B*R : (g+1)*B*R]`` and rank ``r`` takes its ``r``-th contiguous slice of ``B``. A run on
``R`` ranks therefore sees exactly the global batches a 1-rank run with batch ``B*R`` sees, and a
resumed run gets the same permutation back from ``(seed, epoch)``. The last incomplete global
batch is dropped.
"""

from __future__ import annotations

from collections.abc import Iterator, Sized

import numpy as np
from torch.utils.data import DistributedSampler

from walt.utils.keyed_random import keyed_permutation


class GlobalPermutationSampler(DistributedSampler):
    """Indices for one rank; use with ``DataLoader(batch_size=batch_size, drop_last=True)``.

    It subclasses ``DistributedSampler`` so that Lightning leaves it in place instead of wrapping
    it in another distributed sampler; ``set_epoch`` is called by Lightning every epoch.
    """

    def __init__(self, dataset: Sized, batch_size: int, num_replicas: int = 1, rank: int = 0, seed: int = 0):
        if batch_size < 1 or num_replicas < 1 or not 0 <= rank < num_replicas:
            raise ValueError(f"invalid batch_size={batch_size}, num_replicas={num_replicas}, rank={rank}")
        self.dataset = dataset
        self.batch_size = batch_size
        self.num_replicas = num_replicas
        self.rank = rank
        self.seed = int(seed)
        self.epoch = 0
        self.shuffle = True
        self.drop_last = True
        self.global_batch = batch_size * num_replicas
        self.num_batches = len(dataset) // self.global_batch
        if self.num_batches == 0:
            raise ValueError(
                f"{len(dataset)} training samples cannot fill one global batch of {self.global_batch} "
                f"({batch_size} per rank x {num_replicas} ranks)"
            )
        self.num_samples = self.num_batches * batch_size
        self.total_size = self.num_batches * self.global_batch

    def global_batches(self, epoch: int | None = None) -> np.ndarray:
        """(num_batches, num_replicas, batch_size) indices of every global batch of ``epoch``."""
        epoch = self.epoch if epoch is None else epoch
        perm = keyed_permutation(self.seed, len(self.dataset), "epoch", epoch)
        return perm[: self.total_size].reshape(self.num_batches, self.num_replicas, self.batch_size)

    def __iter__(self) -> Iterator[int]:
        return iter(self.global_batches()[:, self.rank, :].reshape(-1).tolist())

    def __len__(self) -> int:
        return self.num_samples

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)
