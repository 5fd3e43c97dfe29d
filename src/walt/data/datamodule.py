"""``WaltDataModule``: the LightningDataModule every training task shares."""

from __future__ import annotations

import functools
import logging
from collections.abc import Mapping
from typing import Any

import lightning as L
from lightning.fabric.utilities.seed import pl_worker_init_function
from torch.utils.data import DataLoader

from walt.data.dataset import SceneDataset, collate_scenes
from walt.data.index import SceneFilter
from walt.data.navsim import ReadPolicy
from walt.data.sampler import GlobalPermutationSampler, ResumableLoader, fit_progress
from walt.data.splits import SPLITS, Split, SplitSpec, build_split, check_disjoint
from walt.data.tokens import TokenSource
from walt.utils.keyed_random import keyed_generator

log = logging.getLogger(__name__)


class WaltDataModule(L.LightningDataModule):
    """Train / val / test scene datasets from NAVSIM-format logs.

    Args:
        splits: ``{name: SplitSpec fields or None}`` for ``train``, ``val``, ``test``; a ``None``
            split is absent. The splits must not share a log.
        index_dir: where scene-index caches are kept (``None``: no cache).
        batch_size: the *global* training batch; each of R ranks loads ``batch_size / R``. A training
            stage passes its own (``<stage>.train.batch_size``); without one, only the datasets serve.
        eval_batch_size: global batch for val/test (default: ``batch_size``).
        num_workers: DataLoader worker processes per rank.
        num_history_frames, num_future_frames, has_route: navsim's scene filter.
        strict, skip_bad, skip_irregular, spacing_tolerance_s: the :class:`ReadPolicy`.
        index_workers: processes used to parse logs when an index is (re)built.
        seed: keys the per-epoch permutation of the training set.
        group_size: G > 1 keeps groups of up to G consecutive scenes of one log together in the training
            permutation (``walt.data.sampler.group_order``): batches with same-clip neighbours.
        token_source: world-model tokens (``wm_tokens`` in every sample) or ``None``.
        token_store: a token-store directory to read ``wm_tokens`` from (instead of ``token_source``).
        token_store_hash: the world-model config hash the store must have been built with (``None``:
            not checked, a warning names the store's hash).
        shuffle_tokens: the ``blind`` control: every scene gets the tokens of another scene of its
            split (a fixed derangement keyed by ``seed`` and the split).
    """

    def __init__(
        self,
        splits: Mapping[str, Mapping[str, Any] | SplitSpec | None],
        index_dir: str | None = None,
        batch_size: int | None = None,
        eval_batch_size: int | None = None,
        num_workers: int = 0,
        num_history_frames: int = 4,
        num_future_frames: int = 10,
        has_route: bool = True,
        strict: bool = False,
        skip_bad: bool = False,
        skip_irregular: bool = False,
        spacing_tolerance_s: float = 0.1,
        index_workers: int = 0,
        seed: int = 0,
        group_size: int = 1,
        token_source: TokenSource | None = None,
        token_store: str | None = None,
        token_store_hash: str | None = None,
        shuffle_tokens: bool = False,
        progress: bool = True,
    ):
        super().__init__()
        unknown = set(splits) - set(SPLITS)
        if unknown:
            raise ValueError(f"unknown split name(s) {sorted(unknown)}; expected a subset of {SPLITS}")
        self.specs = {
            name: spec if isinstance(spec, SplitSpec) else SplitSpec(**dict(spec))
            for name, spec in splits.items()
            if spec is not None
        }
        if not self.specs:
            raise ValueError("WaltDataModule needs at least one split")
        for name in ("val", "test"):
            if name in self.specs and self.specs[name].frame_interval != 1:
                raise ValueError(
                    f"split '{name}' must be cut with frame_interval=1 (got {self.specs[name].frame_interval}): "
                    "evaluation pairs adjacent scenes; narrow it with `logs` or `tokens` instead"
                )
        self.index_dir = index_dir
        self.batch_size = None if batch_size is None else int(batch_size)
        self.eval_batch_size = eval_batch_size or batch_size
        self.num_workers = int(num_workers)
        self.scene_filter = SceneFilter(num_history_frames, num_future_frames, None, has_route)
        self.policy = ReadPolicy(strict, skip_bad, skip_irregular, spacing_tolerance_s)
        self.index_workers = int(index_workers)
        self.seed = int(seed)
        self.group_size = int(group_size)
        if self.group_size < 1:
            raise ValueError(f"group_size={group_size}: a group holds at least one scene")
        if token_source is not None and token_store is not None:
            raise ValueError("give token_source or token_store, not both")
        self.token_source = token_source
        self.token_store = token_store
        self.token_store_hash = token_store_hash
        self.shuffle_tokens = bool(shuffle_tokens)
        self.progress = progress
        self.splits: dict[str, Split] = {}
        self.datasets: dict[str, SceneDataset] = {}

    # -------------------------------------------------------------- setup

    def build_splits(self) -> dict[str, Split]:
        """Index every split (cached) and check that no two share a log."""
        splits = {
            name: build_split(
                name, spec, self.scene_filter, self.policy, self.index_dir, self.index_workers, self.progress
            )
            for name, spec in self.specs.items()
        }
        check_disjoint(splits)
        return splits

    def prepare_data(self) -> None:
        # runs once per node before setup: builds the index caches the other ranks then only load
        self.splits = self.build_splits()

    def setup(self, stage: str | None = None) -> None:
        if self.datasets:
            return
        if not self.splits:
            self.splits = self.build_splits()
        if self.token_store is not None and self.token_source is None:
            from walt.data.token_store import TokenStore

            self.token_source = TokenStore(self.token_store, self.token_store_hash)
            if self.token_store_hash is None:
                log.warning(
                    "token store %s (world-model hash %s) used without a hash check",
                    self.token_store,
                    self.token_source.config_hash,
                )
        shuffle_seed = self.seed if self.shuffle_tokens else None
        self.datasets = {
            name: SceneDataset(s.index, name, self.token_source, shuffle_seed) for name, s in self.splits.items()
        }

    # -------------------------------------------------------------- loaders

    def _world(self) -> tuple[int, int]:
        trainer = getattr(self, "trainer", None)
        if trainer is None:
            return 1, 0
        return trainer.world_size, trainer.global_rank

    def _per_rank(self, global_batch: int | None, world: int, what: str) -> int:
        if global_batch is None:
            raise ValueError(
                f"{what} is not set: a training stage sets it from its <stage>.train.batch_size "
                "(or pass WaltDataModule(batch_size=...))"
            )
        if int(global_batch) % world:
            raise ValueError(f"{what}={global_batch} is not divisible by the {world} ranks")
        return int(global_batch) // world

    def has_split(self, split: str) -> bool:
        """Whether ``split`` is configured (real logs may come without a val split)."""
        return split in self.specs

    def dataset(self, split: str) -> SceneDataset:
        if split not in self.datasets:
            configured = sorted(self.datasets) or "none yet: call setup()"
            raise KeyError(f"split '{split}' is not configured (configured: {configured})")
        return self.datasets[split]

    def _loader(self, split: str, batch_size: int, sampler=None) -> DataLoader:
        world, rank = self._world()
        resumable = {} if sampler is None else {"progress": fit_progress(self)}
        return (DataLoader if sampler is None else ResumableLoader)(
            self.dataset(split),
            batch_size=batch_size,
            sampler=sampler,
            shuffle=False,
            drop_last=sampler is not None,
            num_workers=self.num_workers,
            collate_fn=collate_scenes,
            worker_init_fn=functools.partial(pl_worker_init_function, rank=rank) if self.num_workers else None,
            generator=keyed_generator(self.seed, "dataloader", split, rank),
            persistent_workers=self.num_workers > 0,
            **resumable,
        )

    def train_batches(self) -> int:
        """Global training batches per epoch (the last incomplete one is dropped)."""
        return len(self.dataset("train")) // self._per_rank(self.batch_size, 1, "the training batch_size")

    def train_dataloader(self) -> DataLoader:
        world, rank = self._world()
        per_rank = self._per_rank(self.batch_size, world, "the training batch_size")
        train = self.dataset("train")
        logs = train.index.arrays["log"] if self.group_size > 1 else None
        sampler = GlobalPermutationSampler(train, per_rank, world, rank, self.seed, self.group_size, logs)
        return self._loader("train", per_rank, sampler)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", self._per_rank(self.eval_batch_size, self._world()[0], "data.eval_batch_size"))

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", self._per_rank(self.eval_batch_size, self._world()[0], "data.eval_batch_size"))
