"""Stage 1 as the paper writes it, and the switches beyond it: L_rec per trajectory in metres and
radians, the kinematic term, the logit scale's own rate, the centred teacher, same-log batches, and
plan noise keyed by log."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from walt.data.sampler import GlobalPermutationSampler, group_order
from walt.models.alignment import WALTAlignment, normalized_mean, retrieval_accuracy
from walt.models.flow import RectifiedFlow
from walt.models.kinematics import kinematic_l1, kinematics
from walt.models.objectives import TokenizerObjective
from walt.models.optim import OptimConfig, configure_optimizer
from walt.models.tokenizer import TokenizerConfig
from walt.utils.keyed_random import KeyedRandom, keyed_permutation


class ShiftTokenizer(nn.Module):
    """A stand-in whose reconstruction is the input plus a known error ``delta`` (P, 3)."""

    def __init__(self, delta: torch.Tensor, std: torch.Tensor):
        super().__init__()
        self.delta, self.mean, self.std = delta, torch.zeros_like(std), std

    def normalize(self, traj):
        return (traj - self.mean) / self.std

    def denormalize(self, traj_n):
        return traj_n * self.std + self.mean

    def forward(self, traj, mask=None):
        return {"recon_n": self.normalize(traj + self.delta)}


def _objective(**kw) -> TokenizerObjective:
    return TokenizerObjective(TokenizerConfig().p_sem, seed=0, lambda_rec=1.0, **kw)


def test_paper_l_rec_is_the_l1_norm_of_each_trajectory_in_metres_and_radians():
    delta = torch.zeros(8, 3)
    delta[:, 0] = 0.1  # 10 cm ahead at every waypoint
    delta[7, 2] = -0.2  # 0.2 rad of heading at the last one
    std = torch.full((8, 3), 4.0)
    batch = {"trajectory": torch.randn(5, 8, 3), "scene_idx": torch.arange(5)}
    tok = ShiftTokenizer(delta, std)
    _, paper = _objective(rec_loss="paper").reconstruct(tok, batch, None)
    assert paper["rec"].item() == pytest.approx(8 * 0.1 + 0.2, abs=1e-5)  # = 1.0 per trajectory
    _, normalized = _objective(rec_loss="normalized").reconstruct(tok, batch, None)
    assert normalized["rec"].item() == pytest.approx((8 * 0.1 + 0.2) / 4.0 / 24, abs=1e-6)  # mean of delta / std
    assert "kinematics" not in paper
    with pytest.raises(ValueError, match="unknown reconstruction loss"):
        _objective(rec_loss="metres")


def test_kinematics_of_a_hand_computed_plan():
    poses = torch.zeros(1, 8, 3)
    poses[0, :, 0] = torch.tensor([1.0, 3.0, 6.0, 10.0, 15.0, 21.0, 28.0, 36.0])  # 2, 4, 6 ... m/s
    poses[0, :, 2] = 0.05 * torch.arange(1, 9) ** 2  # yaw rates 0.1, 0.3, 0.5 ... rad/s
    k = kinematics(poses)
    assert torch.allclose(k["velocity"][0, :, 0], 2.0 * torch.arange(1, 9))
    assert torch.allclose(k["acceleration"][0, :, 0], torch.full((7,), 4.0))
    assert torch.allclose(k["jerk"][0], torch.zeros(6, 2))
    assert torch.allclose(k["yaw_rate"][0], 0.1 * (2 * torch.arange(1, 9) - 1))
    assert torch.allclose(k["yaw_acceleration"][0], torch.full((7,), 0.4))
    shifted = poses.clone()
    shifted[0, 3, 0] += 0.5  # one waypoint 0.5 m ahead: accelerations +2, -4, +2 m/s^2; jerks 4, -12, 12, -4
    expected = (2 + 4 + 2) / 0.7 + (4 + 12 + 12 + 4) / 0.5  # in units of EC's thresholds
    assert kinematic_l1(shifted, poses).item() == pytest.approx(expected, rel=1e-5)
    wrapped = torch.zeros(1, 8, 3)
    wrapped[0, :, 2] = torch.tensor([3.0, 3.1, -3.1, -3.0, -2.9, -2.8, -2.7, -2.6])  # turning through +-pi
    rate = kinematics(wrapped)["yaw_rate"][0]
    assert torch.allclose(rate[2], torch.tensor(2 * (2 * math.pi - 6.2)), atol=1e-4)  # 0.083 rad in 0.5 s
    assert rate.abs().max() < 6.1  # the first step, 0 -> 3.0 rad, is the largest
    turned = poses.clone()
    turned[0, 3, 2] += 0.05  # 0.05 rad at one waypoint: yaw rates +-0.1, yaw accelerations 0.2, -0.4, 0.2
    assert kinematic_l1(turned, poses).item() == pytest.approx(0.2 / 0.1 + 0.8 / 0.1, rel=1e-4)


def test_the_kinematic_term_is_added_with_its_weight():
    delta = torch.zeros(8, 3)
    delta[3, 0] = 0.5
    tok = ShiftTokenizer(delta, torch.ones(8, 3))
    batch = {"trajectory": torch.zeros(2, 8, 3), "scene_idx": torch.arange(2)}
    objective = _objective(lambda_kinematics=0.5)
    _, rec = objective.reconstruct(tok, batch, None)
    expected = (2 + 4 + 2) / 0.7 + (4 + 12 + 12 + 4) / 0.5
    assert rec["kinematics"].item() == pytest.approx(expected, rel=1e-5)
    assert objective.reconstruction_total(rec).item() == pytest.approx(0.5 + 0.5 * expected, rel=1e-5)


def _toy_alignment(steps: int, scale_reach: float | None, lr: float = 1e-3) -> list[float]:
    """L_WALT on a separable problem with a fixed margin: student i is teacher i's one-hot plus a large
    shared part (S_ii - S_ij = 0.023 for every j), the projector the identity, so only alpha learns.
    alpha after every step."""
    align = WALTAlignment(8, 8, hidden=16, scale_reach=scale_reach)
    align.projector = nn.Identity()
    opt = configure_optimizer(align, OptimConfig(lr=lr, weight_decay=0.0), steps)["optimizer"]
    teacher = torch.eye(8)[:, None, :]  # (8 samples, 1 token, 8 channels)
    student = teacher + 15.0
    alphas = []
    for _ in range(steps):
        loss = align(student, teacher)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        align.clamp_()
        alphas.append(float(align.logit_scale.detach().exp()))
    return alphas


def test_alpha_reaches_its_bound_on_a_separable_problem_with_its_own_rate():
    own = _toy_alignment(200, scale_reach=0.5)
    shared = _toy_alignment(200, scale_reach=None)
    assert own[-1] == pytest.approx(100.0, rel=1e-4)  # at the bound, within the schedule
    assert own[49] < 100.0  # not at once: the rate is ln(100 * 0.07) / (0.5 * 200) per step
    # at the shared rate Adam moves s by about lr per step (a little more while the gradient grows)
    assert 1 / 0.07 < shared[-1] < 1 / 0.07 * math.exp(1.1 * 200 * 1e-3) < 20.0


def test_the_logit_scale_gets_a_parameter_group_of_its_own():
    align = WALTAlignment(4, 4, hidden=8, scale_reach=0.25)
    groups = configure_optimizer(align, OptimConfig(lr=1e-4, weight_decay=0.1), 1000)["optimizer"].param_groups
    own = [g for g in groups if any(p is align.logit_scale for p in g["params"])]
    assert len(own) == 1 and len(own[0]["params"]) == 1 and own[0]["weight_decay"] == 0.0
    assert own[0]["lr"] == pytest.approx(math.log(100 * 0.07) / (0.25 * 1000))
    assert sum(len(g["params"]) for g in groups) == len(list(align.parameters()))
    with pytest.raises(ValueError, match="scale_reach"):
        WALTAlignment(4, 4, scale_reach=1.5)
    from walt.models.optim import param_groups

    with pytest.raises(ValueError, match="not trainable parameters"):
        param_groups(align, 0.0, own_rates={"logit_scales": 1e-3})


def test_a_centred_teacher_has_zero_mean_and_ignores_a_constant_token():
    g = torch.Generator().manual_seed(0)
    n, m, d = 12, 5, 6
    tokens = torch.randn(n, m, d, generator=g) + 10.0 * torch.randn(m, d, generator=g)  # a big shared part
    align = WALTAlignment(4, d, hidden=8, centre_teacher=True, teacher_tokens=m)
    align.set_teacher_mean(tokens.double().mean(0))
    assert torch.allclose((tokens - align.teacher_mean).mean(0), torch.zeros(m, d), atol=1e-5)
    h = align.teacher(tokens)
    assert torch.allclose(h, normalized_mean(tokens - tokens.mean(0)), atol=1e-6)
    shifted = tokens + 3.0 * torch.randn(m, d, generator=g)  # a constant token added to every scene
    align.set_teacher_mean(shifted.double().mean(0))
    assert torch.allclose(align.teacher(shifted), h, atol=1e-5)
    u = torch.randn(n, d, generator=g)
    assert retrieval_accuracy(u, align.teacher(shifted)) == retrieval_accuracy(u, h)
    raw = WALTAlignment(4, d, hidden=8)
    assert not torch.allclose(raw.teacher(shifted), raw.teacher(tokens), atol=1e-3)  # what centring removes
    with pytest.raises(RuntimeError, match="does not centre"):
        raw.set_teacher_mean(tokens.mean(0))


def _logs(lengths) -> np.ndarray:
    return np.repeat(np.arange(len(lengths)), lengths)


def _whole_groups(order: np.ndarray, logs: np.ndarray, size: int) -> bool:
    """Can each log's scenes be cut into groups of ``size`` (shifted by some offset) that are each
    contiguous and in time order in ``order``?"""
    where = np.empty(len(order), dtype=np.int64)
    where[order] = np.arange(len(order))
    for log in np.unique(logs):
        rows = np.flatnonzero(logs == log)
        ok = False
        for offset in range(size):
            chunks = (np.arange(len(rows)) + offset) // size
            ok = ok or all(np.all(np.diff(where[rows[chunks == c]]) == 1) for c in np.unique(chunks))
        if not ok:
            return False
    return True


def test_groups_of_consecutive_scenes_stay_together_and_every_scene_comes_once():
    logs = _logs([6, 7, 5, 6, 3, 9, 1, 4])
    orders = [group_order(logs, 4, seed=3, epoch=e) for e in range(4)]
    for order in orders:
        assert sorted(order.tolist()) == list(range(len(logs)))
        assert _whole_groups(order, logs, 4)
    assert not np.array_equal(orders[0], orders[1])
    assert not _whole_groups(keyed_permutation(3, len(logs), "epoch", 0), logs, 4)  # what the test can see
    with pytest.raises(ValueError, match="contiguous"):
        group_order(np.array([0, 0, 1, 0]), 2, 0, 0)


def test_the_group_sampler_is_the_same_on_one_and_two_ranks():
    logs = _logs([6, 7, 5, 6, 3, 9, 1, 4, 8])
    data = list(range(len(logs)))
    one = list(GlobalPermutationSampler(data, 8, 1, 0, seed=1, group_size=4, logs=logs))
    ranks = [list(GlobalPermutationSampler(data, 4, 2, r, seed=1, group_size=4, logs=logs)) for r in range(2)]
    two = [i for b in range(len(one) // 8) for r in range(2) for i in ranks[r][4 * b : 4 * b + 4]]
    assert one == two and len(one) == 8 * (len(logs) // 8)
    assert one == group_order(logs, 4, 1, 0)[: len(one)].tolist()
    plain = list(GlobalPermutationSampler(data, 8, 1, 0, seed=1))
    assert plain == keyed_permutation(1, len(logs), "epoch", 0)[: len(plain)].tolist()  # G = 1: unchanged
    with pytest.raises(ValueError, match="group_size"):
        GlobalPermutationSampler(data, 8, group_size=4)


def test_log_keyed_plan_noise_is_shared_within_a_log_and_differs_across_logs():
    flow = RectifiedFlow()
    logs = torch.tensor([0, 0, 0, 1, 1, 2])
    z = flow.plan_noise(7, logs, (2, 32), per="log")
    assert torch.equal(z[0], z[1]) and torch.equal(z[1], z[2]) and torch.equal(z[3], z[4])
    assert not torch.allclose(z[0], z[3]) and not torch.allclose(z[3], z[5])
    scenes = torch.arange(6)
    fresh = flow.plan_noise(7, scenes, (2, 32))
    assert torch.equal(fresh, KeyedRandom(7, "plan_noise").normal(0, scenes, (2, 32)))  # the paper's, unchanged
    assert not torch.allclose(fresh[0], fresh[1])
    assert torch.equal(flow.plan_noise(7, scenes, (2, 32), per="zero"), torch.zeros(6, 2, 32))
    with pytest.raises(ValueError, match="unknown plan noise"):
        flow.plan_noise(7, scenes, (2, 32), per="clip")
