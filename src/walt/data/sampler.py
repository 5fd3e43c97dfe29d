"""One global permutation per epoch, sliced contiguously per rank.

Every rank draws the same keyed permutation of the whole train set; global batch ``g`` is
``perm[g*B*R : (g+1)*B*R]`` and rank ``r`` takes its ``r``-th contiguous slice of ``B``. A run on
``R`` ranks therefore sees exactly the global batches a 1-rank run with batch ``B*R`` sees, and a
resumed run gets the same permutation back from ``(seed, epoch)``. The last incomplete global
batch is dropped.

With ``group_size`` G > 1 the permutation moves groups of up to G consecutive scenes of one log
instead of single scenes (``group_order``), so a batch holds several neighbouring frames of a clip:
the same-clip negatives of the WALT paper, whose contrastive batch flattens batch and frame
dimensions. Each epoch shifts every log's group boundaries by a keyed offset, so which neighbours
share a group changes; a group may straddle two batches.

``ResumableLoader`` keeps a resumed run on the batches of an uninterrupted one: every
iteration starts at the fit loop's epoch, and the position inside an epoch is part of every
Lightning checkpoint, so a run resumed from a checkpoint taken after batch ``k`` of epoch ``e``
starts at batch ``k`` of that epoch's permutation. Every other draw of training is keyed by (seed,
epoch, step, scene), never taken from a global random stream.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sized

import numpy as np
from torch.utils.data import DataLoader, DistributedSampler

from walt.utils.keyed_random import KeyedRandom, keyed_permutation


class GlobalPermutationSampler(DistributedSampler):
    """Indices for one rank; use with ``DataLoader(batch_size=batch_size, drop_last=True)``.

    It subclasses ``DistributedSampler`` so that Lightning leaves it in place instead of wrapping
    it in another distributed sampler; ``set_epoch`` is called by Lightning every epoch.
    """

    def __init__(
        self,
        dataset: Sized,
        batch_size: int,
        num_replicas: int = 1,
        rank: int = 0,
        seed: int = 0,
        group_size: int = 1,
        logs: np.ndarray | None = None,
    ):
        """``logs`` (N,): each sample's log, with a log's samples contiguous and in time order (a
        scene index's rows); needed when ``group_size`` > 1."""
        if batch_size < 1 or num_replicas < 1 or not 0 <= rank < num_replicas:
            raise ValueError(f"invalid batch_size={batch_size}, num_replicas={num_replicas}, rank={rank}")
        if group_size < 1 or (group_size > 1 and (logs is None or len(logs) != len(dataset))):
            raise ValueError(f"group_size={group_size} needs group_size >= 1 and every sample's log")
        self.group_size = int(group_size)
        self.logs = None if logs is None else np.asarray(logs, dtype=np.int64)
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
        self._resume: tuple[int, int] | None = None

    def global_batches(self, epoch: int | None = None) -> np.ndarray:
        """(num_batches, num_replicas, batch_size) indices of every global batch of ``epoch``."""
        epoch = self.epoch if epoch is None else epoch
        if self.group_size == 1:
            perm = keyed_permutation(self.seed, len(self.dataset), "epoch", epoch)
        else:
            perm = group_order(self.logs, self.group_size, self.seed, epoch)
        return perm[: self.total_size].reshape(self.num_batches, self.num_replicas, self.batch_size)

    def __iter__(self) -> Iterator[int]:
        start = 0
        if self._resume is not None:  # once: the iteration a resumed run continues
            epoch, start = self._resume
            self._resume = None
            start = start if epoch == self.epoch else 0
        return iter(self.global_batches()[start:, self.rank, :].reshape(-1).tolist())

    def resume(self, epoch: int, batches: int) -> None:
        """Make the next iteration start after the first ``batches`` global batches of ``epoch`` (at the
        next epoch's first batch once ``epoch`` is complete)."""
        epoch, batches = int(epoch), int(batches)
        if not 0 <= batches <= self.num_batches:
            raise ValueError(f"cannot resume at batch {batches} of an epoch of {self.num_batches} batches")
        if batches == self.num_batches:
            epoch, batches = epoch + 1, 0
        self.epoch = epoch  # before any iteration: a multi-process loader draws its indices when created
        self._resume = (epoch, batches)

    def __len__(self) -> int:
        return self.num_samples

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)


def group_order(logs: np.ndarray, group_size: int, seed: int, epoch: int) -> np.ndarray:
    """A keyed order of all samples in which groups of up to ``group_size`` consecutive samples of one
    log stay together and in time order, and the groups are permuted.

    ``logs`` (N,): each sample's log, a log's samples contiguous and in time order. A log's group
    boundaries are shifted by a keyed offset in [0, G) per (epoch, log), so its first and last groups
    may be shorter; every sample appears exactly once.
    """
    logs = np.asarray(logs, dtype=np.int64)
    n = len(logs)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    new_log = np.r_[True, logs[1:] != logs[:-1]]
    starts = np.flatnonzero(new_log)  # the first sample of each log
    if len(starts) != len(np.unique(logs)):
        raise ValueError("group_order needs each log's samples contiguous")
    run = np.cumsum(new_log) - 1  # (N,) which log each sample is in, 0 ... L - 1
    position = np.arange(n) - starts[run]  # position inside its log
    offsets = (KeyedRandom(seed, "group_shift").bits(epoch, np.arange(len(starts)), 1)[:, 0] % group_size).astype(
        np.int64
    )
    chunk = (position + offsets[run]) // group_size  # group inside its log
    group = np.cumsum(np.r_[True, (run[1:] != run[:-1]) | (chunk[1:] != chunk[:-1])]) - 1  # (N,) global group id
    place = np.empty(group[-1] + 1, dtype=np.int64)  # each group's place in this epoch's order
    place[keyed_permutation(seed, len(place), "group_epoch", epoch)] = np.arange(len(place))
    return np.lexsort((np.arange(n), place[group])).astype(np.int64)


class ResumableLoader(DataLoader):
    """The training ``DataLoader`` of a ``GlobalPermutationSampler`` that a resumed run continues exactly.

    ``progress`` returns the fit loop's position, ``(epoch, batches of it trained)`` (its
    ``epoch_progress.current.processed`` and ``batch_progress.current.processed``; ``None`` without a
    trainer). Batches the loader has produced are not all trained: loader workers run ahead.

    - ``state_dict`` (saved in every checkpoint) is the epoch and the batches of it trained;
      Lightning calls ``load_state_dict`` before it iterates when it restarts inside an epoch, and
      the sampler starts at the next batch.
    - Each iteration first sets the sampler to the fit loop's epoch. Resumed from an end-of-epoch
      checkpoint, Lightning restores its loops without restarting the loader, and a multi-process
      loader draws its indices when its iterator is created, before Lightning's ``set_epoch``: the
      first resumed epoch would otherwise have epoch 0's order.

    With another sampler (Lightning substitutes one for ``overfit_batches``) it is a plain loader.
    """

    def __init__(self, *args, progress: Callable[[], tuple[int, int] | None], **kwargs):
        super().__init__(*args, **kwargs)
        self.progress = progress

    def _sampler(self) -> GlobalPermutationSampler | None:
        return self.sampler if isinstance(self.sampler, GlobalPermutationSampler) else None

    def __iter__(self):
        sampler, position = self._sampler(), self.progress()
        if sampler is not None and sampler._resume is None and position is not None:
            sampler.set_epoch(position[0])
        return super().__iter__()

    def state_dict(self) -> dict[str, int]:
        sampler, position = self._sampler(), self.progress()
        if sampler is None or position is None:
            return {}
        return {"epoch": int(sampler.epoch), "batches": int(position[1])}

    def load_state_dict(self, state: dict[str, int]) -> None:
        if state and (sampler := self._sampler()) is not None:
            sampler.resume(state["epoch"], state["batches"])


def fit_progress(module) -> Callable[[], tuple[int, int] | None]:
    """``progress`` for the loader of a data module: its trainer's fit-loop position, ``(epoch, batches
    of it trained)``, or ``None`` before a trainer is attached."""

    def position() -> tuple[int, int] | None:
        trainer = getattr(module, "trainer", None)
        if trainer is None:
            return None
        loop = trainer.fit_loop
        return int(loop.epoch_progress.current.processed), int(loop.epoch_loop.batch_progress.current.processed)

    return position
