"""The global-permutation sampler: R ranks see the global batches one rank sees."""

import numpy as np
import pytest

from walt.data.sampler import GlobalPermutationSampler


def _batches(sampler, epoch):
    sampler.set_epoch(epoch)
    idx = np.array(list(sampler))
    return idx.reshape(-1, sampler.batch_size)


@pytest.mark.parametrize("world", [2, 3])
def test_ranks_get_contiguous_slices_of_the_single_rank_batches(world):
    data = range(103)
    per_rank = 4
    single = GlobalPermutationSampler(data, per_rank * world, num_replicas=1, rank=0, seed=5)
    ranks = [GlobalPermutationSampler(data, per_rank, num_replicas=world, rank=r, seed=5) for r in range(world)]
    for epoch in (0, 1):
        ref = _batches(single, epoch)
        parts = [_batches(s, epoch) for s in ranks]
        assert ref.shape == (103 // (per_rank * world), per_rank * world)
        np.testing.assert_array_equal(np.concatenate(parts, axis=1), ref)
        assert len(np.unique(ref)) == ref.size  # a permutation: no sample twice in an epoch
    assert not np.array_equal(_batches(single, 0), _batches(single, 1))
    assert len(ranks[0]) == ref.shape[0] * per_rank


def test_drop_last_and_errors():
    s = GlobalPermutationSampler(range(10), 4)
    assert len(s) == 8 and len(list(s)) == 8
    with pytest.raises(ValueError, match="cannot fill one global batch"):
        GlobalPermutationSampler(range(7), 4, num_replicas=2)
    with pytest.raises(ValueError, match="invalid"):
        GlobalPermutationSampler(range(7), 2, num_replicas=2, rank=2)


def test_same_seed_and_epoch_reproduce_after_restart():
    a = GlobalPermutationSampler(range(50), 5, seed=1)
    b = GlobalPermutationSampler(range(50), 5, seed=1)
    a.set_epoch(3)
    b.set_epoch(3)
    assert list(a) == list(b)
