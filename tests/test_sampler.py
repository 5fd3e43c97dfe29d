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


def test_a_resumed_sampler_continues_with_the_batches_an_uninterrupted_one_has_left():
    full = GlobalPermutationSampler(range(50), 5, seed=1)
    expected = _batches(full, 2)
    resumed = GlobalPermutationSampler(range(50), 5, seed=1)
    resumed.resume(2, 3)
    assert resumed.epoch == 2  # before any iteration: a multi-process loader draws its indices at once
    np.testing.assert_array_equal(np.array(list(resumed)).reshape(-1, 5), expected[3:])
    np.testing.assert_array_equal(_batches(resumed, 2), expected)  # only the first iteration skips
    done = GlobalPermutationSampler(range(50), 5, seed=1)
    done.resume(2, 10)  # the epoch was complete: the next one starts at its first batch
    assert done.epoch == 3 and list(done) == list(full.global_batches(3).reshape(-1))
    other = GlobalPermutationSampler(range(50), 5, seed=1)
    other.resume(2, 3)
    other.set_epoch(4)  # a position in another epoch does not apply
    assert len(list(other)) == 50
    with pytest.raises(ValueError, match="batch 11 of an epoch of 10"):
        other.resume(0, 11)


def test_a_resumable_loader_saves_the_trained_batches_not_the_loaded_ones():
    from walt.data.sampler import ResumableLoader

    def loader(progress):
        sampler = GlobalPermutationSampler(range(50), 5, seed=1)
        return ResumableLoader(range(50), batch_size=5, sampler=sampler, drop_last=True, progress=progress)

    trained = [0]
    first = loader(lambda: (2, trained[0]))
    batches = iter(first)  # the fit loop's epoch 2: the sampler is set to it as the iteration starts
    loaded = [next(batches).tolist() for _ in range(4)]  # loaded 4, of which 3 were trained
    assert loaded[0] == GlobalPermutationSampler(range(50), 5, seed=1).global_batches(2)[0, 0].tolist()
    trained[0] = 3
    state = first.state_dict()
    assert state == {"epoch": 2, "batches": 3}
    again = loader(lambda: (2, 0))
    again.load_state_dict(state)
    assert next(iter(again)).tolist() == loaded[3]
    # resumed from the end of epoch 2, the loops say epoch 3 and Lightning loads no loader state: the
    # iteration still starts with epoch 3's order, not the new sampler's epoch 0
    after = loader(lambda: (3, 0))
    assert next(iter(after)).tolist() == GlobalPermutationSampler(range(50), 5, seed=1).global_batches(3)[0, 0].tolist()
    plain = ResumableLoader(range(10), batch_size=2, progress=lambda: (0, 1))  # another sampler: no position
    assert plain.state_dict() == {} and len(list(plain)) == 5
    plain.load_state_dict({})
