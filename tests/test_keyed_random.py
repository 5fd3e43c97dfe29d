"""Keyed randomness: a sample's draws depend on (seed, stream, epoch, index) only."""

import numpy as np
import torch

from walt.utils.keyed_random import KeyedRandom, keyed_generator, keyed_permutation, splitmix64

MASK = (1 << 64) - 1


def _splitmix64_reference(x: int) -> int:
    z = (x + 0x9E3779B97F4A7C15) & MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
    return z ^ (z >> 31)


def test_splitmix64_known_values():
    assert int(splitmix64(np.array([0], dtype=np.uint64))[0]) == 0xE220A8397B1DCDAF  # SplitMix64(0), first output
    xs = np.array([1, 2**63, MASK, 123456789], dtype=np.uint64)
    assert [int(v) for v in splitmix64(xs)] == [_splitmix64_reference(int(x)) for x in xs]


def test_draws_do_not_depend_on_batch_composition():
    kr = KeyedRandom(seed=7, stream="flow_noise")
    idx = torch.arange(16)
    full = kr.normal(3, idx, (2, 5))
    halves = torch.cat([kr.normal(3, idx[:8], (2, 5)), kr.normal(3, idx[8:], (2, 5))])
    shuffled = kr.normal(3, idx.flip(0), (2, 5)).flip(0)
    torch.testing.assert_close(full, halves, rtol=0, atol=0)
    torch.testing.assert_close(full, shuffled, rtol=0, atol=0)
    assert full.shape == (16, 2, 5) and full.dtype == torch.float32


def test_keys_separate_streams_epochs_and_seeds():
    idx = torch.arange(64)
    a = KeyedRandom(0, "a").uniform(0, idx, (4,))
    assert not torch.equal(a, KeyedRandom(0, "b").uniform(0, idx, (4,)))
    assert not torch.equal(a, KeyedRandom(0, "a").uniform(1, idx, (4,)))
    assert not torch.equal(a, KeyedRandom(1, "a").uniform(0, idx, (4,)))
    torch.testing.assert_close(a, KeyedRandom(0, "a").uniform(0, idx, (4,)), rtol=0, atol=0)


def test_distributions():
    idx = torch.arange(50_000)
    u = KeyedRandom(1, "u").uniform(0, idx, (4,), dtype=torch.float64)
    assert u.min() > 0.0 and u.max() < 1.0
    assert abs(u.mean().item() - 0.5) < 3e-3 and abs(u.var().item() - 1 / 12) < 2e-3
    z = KeyedRandom(1, "z").normal(0, idx, (4,), dtype=torch.float64)
    assert abs(z.mean().item()) < 1e-2 and abs(z.std().item() - 1.0) < 1e-2
    assert abs((z.abs() < 1.0).double().mean().item() - 0.6827) < 5e-3
    m = KeyedRandom(1, "m").bernoulli(0.5, 0, idx)
    assert m.dtype == torch.bool and abs(m.double().mean().item() - 0.5) < 1e-2


def test_generators_and_permutations_are_reproducible():
    a = torch.randn(5, generator=keyed_generator(3, "x", 1))
    torch.testing.assert_close(a, torch.randn(5, generator=keyed_generator(3, "x", 1)), rtol=0, atol=0)
    assert not torch.equal(a, torch.randn(5, generator=keyed_generator(3, "x", 2)))
    p = keyed_permutation(0, 1000, "epoch", 4)
    assert sorted(p.tolist()) == list(range(1000))
    np.testing.assert_array_equal(p, keyed_permutation(0, 1000, "epoch", 4))
    assert not np.array_equal(p, keyed_permutation(0, 1000, "epoch", 5))
