"""Stage 2: rectified flow, the TrajDiT planner, targets, REPA-Traj, the blind control and FLOPs."""

from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np
import pytest
import torch

from walt.analysis.flops import count_flops, head_flops
from walt.data.dataset import derangement
from walt.models.flow import RectifiedFlow
from walt.models.planner import PlannerConfig, SingleStreamBlock, TrajDiT, attention
from walt.models.repa import group_tokens, repa_loss
from walt.models.targets import TrajectoryTarget
from walt.models.tokenizer import TokenizerConfig, TrajectoryTokenizer
from walt.tasks.planner import LatentPlanner, PlannerTask, REPATrajPlanner, open_loop_errors

TINY = {"hidden": 32, "heads": 2, "dual_blocks": 1, "single_blocks": 1}
TOK = asdict(TokenizerConfig(hidden=32, depth=1, heads=2))


def scenes(n: int, m: int = 16, d: int = 8, seed: int = 0) -> dict:
    """n scenes with distinct, plausible 4 s trajectories (speed and curvature), tokens and ego status."""
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(1, 9) * 0.5
    speed = 3 + 10 * torch.rand(n, 1, generator=g)
    curv = 0.08 * (torch.rand(n, 1, generator=g) - 0.5)
    yaw = curv * speed * t
    x = torch.where(curv.abs() > 1e-6, torch.sin(yaw) / curv, speed * t)
    y = torch.where(curv.abs() > 1e-6, (1 - torch.cos(yaw)) / curv, 0 * t)
    return {
        "trajectory": torch.stack([x, y, yaw], -1),
        "wm_tokens": torch.randn(n, m, d, generator=g).half(),
        "ego_status": torch.cat([speed, torch.zeros(n, 7)], -1),
        "scene_idx": torch.arange(n),
        "scene_token": [f"scene{i}" for i in range(n)],
    }


FLOW = {"steps": 10, "sample_seed": 0}
OPTIM = {
    "lr": 2e-4,
    "betas": [0.9, 0.95],
    "weight_decay": 0.01,
    "schedule": "cosine",
    "warmup_steps": 5,
    "floor": 0.0,
    "decay_vectors": False,
}


def planner(target: str = "raw", repa: float = 0.0, **model) -> PlannerTask:
    model = {"_target_": "walt.models.planner.TrajDiT", "cond_channels": 8, "cond_grid": (4, 4), "cond_pool": None}
    model |= TINY | model
    torch.manual_seed(0)
    tok = TOK if target == "latent" or repa > 0 else None
    if repa > 0:
        return REPATrajPlanner(target, model, FLOW, OPTIM, seed=0, tokenizer=tok, repa={"weight": repa, "hidden": 16})
    return LatentPlanner(target, model, FLOW, OPTIM, seed=0, tokenizer=tok)


# --------------------------------------------------------------------------------------------- flow


def test_flow_loss_is_zero_at_the_exact_velocity():
    flow = RectifiedFlow(seed=3)
    z = torch.randn(5, 8, 3, dtype=torch.float64)
    t, eps = flow.draw(0, torch.arange(5), (8, 3))
    eps = eps.double()
    assert float(flow.loss(lambda z_t, tt: z - eps, z, t, eps)) == 0.0
    assert float(flow.loss(lambda z_t, tt: z - eps + 0.5, z, t, eps)) == pytest.approx(0.25)
    # the interpolation's endpoints: noise at t = 0, data at t = 1
    assert torch.equal(flow.interpolate(z, eps, torch.zeros(5)), eps)
    assert torch.equal(flow.interpolate(z, eps, torch.ones(5)), z)


def test_flow_draws_are_keyed_per_sample():
    flow = RectifiedFlow(seed=1)
    t, eps = flow.draw(2, torch.tensor([4, 9, 7]), (2, 3))
    t2, eps2 = flow.draw(2, torch.tensor([7, 4]), (2, 3))
    assert torch.equal(t[[2, 0]], t2) and torch.equal(eps[[2, 0]], eps2)  # order and batch do not matter
    t3, _ = flow.draw(3, torch.tensor([4, 9, 7]), (2, 3))
    assert not torch.equal(t, t3)  # a new epoch draws anew
    assert float(t.min()) > 0 and float(t.max()) < 1


@pytest.mark.parametrize("steps", [1, 3, 10])
def test_euler_integrates_a_constant_field_and_the_single_target_field_exactly(steps):
    flow = RectifiedFlow(steps=steps)
    z0 = torch.randn(4, 2, 32, dtype=torch.float64)
    c = torch.randn(4, 2, 32, dtype=torch.float64)
    assert torch.allclose(flow.sample(lambda z, t: c, z0), z0 + c, atol=1e-12)
    # the rectified-flow field of a single target z*: (z* - z) / (1 - t) reaches z* at t = 1
    target = torch.randn(4, 2, 32, dtype=torch.float64)
    field = lambda z, t: (target - z) / (1 - t)[:, None, None]  # noqa: E731
    assert torch.allclose(flow.sample(field, z0), target, atol=1e-12)


# ------------------------------------------------------------------------------------------ planner


def test_same_seed_same_plans_other_seed_other_plans():
    task = planner().eval()
    batch = scenes(6)
    a, b = task.plan(batch), task.plan(batch)
    assert torch.equal(a, b)
    assert not torch.allclose(a, task.plan(batch, sample_seed=1))
    # a scene's plan does not depend on the other scenes of its batch
    sub = {k: (v[[4, 1]] if isinstance(v, torch.Tensor) else [v[4], v[1]]) for k, v in batch.items()}
    assert torch.allclose(task.plan(sub), a[[4, 1]], atol=1e-5)


def test_moving_a_vehicle_to_another_cell_changes_the_plan_only_with_positions():
    torch.manual_seed(0)
    z, t, ego = torch.randn(2, 8, 3), torch.rand(2), torch.randn(2, 8)
    cond = torch.zeros(2, 16, 8)
    cond[:, 5] = 3.0  # one "vehicle" in cell (1, 1) of the 4 x 4 grid
    moved = cond[:, torch.tensor([10 if i == 5 else 5 if i == 10 else i for i in range(16)])]  # now in (2, 2)
    cfg = {"num_tokens": 8, "in_channels": 3, "cond_channels": 8, "cond_grid": (4, 4), **TINY}
    with_pos = TrajDiT(PlannerConfig(**cfg)).eval()
    with torch.no_grad():
        assert (with_pos(z, t, cond, ego) - with_pos(z, t, moved, ego)).abs().max() > 1e-4
    without = TrajDiT(PlannerConfig(**cfg | {"cond_pos": False})).eval()
    perm = torch.randperm(16)
    cond = torch.randn(2, 16, 8)
    with torch.no_grad():
        assert torch.allclose(without(z, t, cond, ego), without(z, t, cond[:, perm], ego), atol=1e-5)


def test_condition_pooling_averages_grid_cells():
    cfg = PlannerConfig(num_tokens=8, in_channels=3, cond_channels=1, cond_grid=(4, 4), cond_pool=(2, 2), **TINY)
    net = TrajDiT(cfg)
    tokens = torch.arange(16.0).reshape(1, 16, 1)  # row-major 4 x 4
    pooled = net.cond_in.pool(tokens)[0, :, 0]
    assert pooled.tolist() == [2.5, 4.5, 10.5, 12.5]
    assert cfg.num_cond_tokens == 5  # 2 x 2 pooled cells + the ego token
    with pytest.raises(ValueError, match="cannot average-pool"):
        PlannerConfig(num_tokens=8, in_channels=3, cond_channels=1, cond_grid=(4, 4), cond_pool=(3, 3))
    with pytest.raises(ValueError, match="no grid"):
        PlannerConfig(num_tokens=8, in_channels=3, cond_channels=1, cond_grid=None)
    no_grid = PlannerConfig(
        num_tokens=8, in_channels=3, cond_channels=1, cond_grid=None, cond_pos=False, cond_pool=None
    )
    assert no_grid.num_cond_tokens is None  # as many as the store holds per scene


@pytest.mark.parametrize("target", ["raw", "latent"])
def test_the_planner_overfits_a_handful_of_scenes(target):
    batch = scenes(6)
    task = planner(target)
    task.target.fit(batch["trajectory"])
    z = task.target.encode(batch["trajectory"])
    before = float((task.eval().sample(batch) - z).pow(2).mean().sqrt())
    steps = 400
    opt = torch.optim.AdamW([p for p in task.parameters() if p.requires_grad], lr=5e-3, weight_decay=0.0)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 0.5 * (1 + math.cos(math.pi * s / steps)))
    task.train()
    for step in range(steps):
        loss = task.objective(task.net, task.target, batch, step).losses["flow"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    task.eval()
    # sampled targets (standardised units) approach the training targets
    after = float((task.sample(batch) - z).pow(2).mean().sqrt())
    assert before > 1.0 and after < 0.5 * (0.3 if target == "raw" else 1.0), (before, after)
    # decoded plans: the best a latent planner can do is its tokenizer's reconstruction of the target
    best = task.target.decode(z)
    ade = float(open_loop_errors(task.plan(batch), best)["ade"])
    assert ade < (1.0 if target == "raw" else 0.2), ade


def test_targets_standardise_per_channel_and_round_trip():
    batch = scenes(64)
    raw = TrajectoryTarget("raw")
    raw.fit(batch["trajectory"])
    z = raw.encode(batch["trajectory"])
    assert z.shape == (64, 8, 3)
    flat = z.reshape(-1, 3).double()
    assert torch.allclose(flat.mean(0), torch.zeros(3, dtype=torch.float64), atol=1e-5)
    assert torch.allclose(flat.std(0), torch.ones(3, dtype=torch.float64), atol=1e-4)
    assert torch.allclose(raw.decode(z), batch["trajectory"], atol=1e-4)
    tok = TrajectoryTokenizer(TokenizerConfig(**TOK))
    latent = TrajectoryTarget("latent", tok)
    latent.fit(batch["trajectory"])
    z = latent.encode(batch["trajectory"])
    assert z.shape == (64, 2, 32) and torch.allclose(z.reshape(-1, 32).mean(0), torch.zeros(32), atol=1e-4)
    assert torch.allclose(latent.decode(z), tok.decode(torch.cat(tok.encode(batch["trajectory"]), -1)), atol=1e-4)
    with pytest.raises(ValueError, match="needs the Stage 1 tokenizer"):
        TrajectoryTarget("latent")


def test_open_loop_errors_by_hand():
    target = torch.zeros(1, 8, 3)
    pred = torch.zeros(1, 8, 3)
    pred[0, :, 0] = torch.arange(1, 9)  # waypoint k is k + 1 m off
    e = open_loop_errors(pred, target)
    assert float(e["ade"]) == pytest.approx(4.5) and float(e["fde"]) == 8.0
    assert [float(e[f"l2_{s}s"]) for s in (1, 2, 3, 4)] == [2.0, 4.0, 6.0, 8.0]  # waypoints at 1, 2, 3, 4 s


# ---------------------------------------------------------------------------------- frozen Stage 1


def test_no_gradient_reaches_the_frozen_tokenizers():
    batch = scenes(4)
    latent, repa = planner("latent"), planner("raw", repa=0.1)
    for task in (latent, repa):
        task.train()
        terms = task.objective(task.net, task.target, batch, 0)
        terms.total.backward()
        (tok,) = task.frozen_tokenizers()
        assert not tok.training
        assert all(p.grad is None and not p.requires_grad for p in tok.parameters())
        assert all(p.grad is not None for p in task.net.parameters() if p.requires_grad)
    assert float(terms.losses["repa"].detach()) > 0
    assert all(p.grad is not None for p in repa.objective.projector.parameters())
    torch.testing.assert_close(terms.total, terms.losses["flow"] + 0.1 * terms.losses["repa"])


def test_repa_groups_consecutive_tokens_and_detaches_the_target():
    hidden = torch.arange(8.0)[None, :, None].expand(1, 8, 3)  # token i holds the value i
    groups = group_tokens(hidden, 2)
    assert groups.shape == (1, 2, 12)
    assert groups[0, 0].tolist() == [v for v in (0, 1, 2, 3) for _ in range(3)]
    assert groups[0, 1].tolist() == [v for v in (4, 5, 6, 7) for _ in range(3)]
    pred = torch.randn(3, 2, 24, requires_grad=True)
    target = torch.randn(3, 2, 24, requires_grad=True)
    repa_loss(pred, target).backward()
    assert pred.grad is not None and target.grad is None
    v = torch.randn(2, 2, 24)
    assert float(repa_loss(v, v)) == pytest.approx(0.0, abs=1e-6)
    assert float(repa_loss(v, -v)) == pytest.approx(2.0)


# ---------------------------------------------------------------------------------------- blind


def test_blind_derangement_moves_every_scene():
    for n in (2, 3, 17, 500):
        d = derangement(n, 0, "val")
        assert sorted(d.tolist()) == list(range(n)) and not np.any(d == np.arange(n))
        assert np.array_equal(d, derangement(n, 0, "val"))
        if n > 3:  # 2 and 3 scenes have only 1 and 2 derangements
            assert not np.array_equal(d, derangement(n, 1, "val"))
    with pytest.raises(ValueError, match="1 scene"):
        derangement(1, 0, "val")


# ---------------------------------------------------------------------------------------- FLOPs


def test_flops_of_a_linear_layer_and_an_attention_block_by_hand():
    lin = torch.nn.Linear(4, 16)
    assert count_flops(lambda: lin(torch.randn(10, 4))) == 2 * 10 * 4 * 16
    b, heads, s, d = 2, 4, 10, 8
    q = torch.randn(b, heads, s, d)
    # QK^T and AV: 2 B heads S^2 d each (RoPE is elementwise, not counted)
    assert count_flops(lambda: attention(q, q, q, torch.arange(s), 1e4)) == 4 * b * heads * s * s * d
    cfg = PlannerConfig(num_tokens=8, in_channels=3, cond_channels=8, cond_grid=(4, 4), hidden=32, heads=2)
    block = SingleStreamBlock(cfg)
    h, mlp = 32, 128
    x, vec = torch.randn(b, s, h), torch.randn(b, h)
    expected = (
        2 * b * h * 3 * h  # modulation: shift, scale, gate
        + 2 * b * s * h * (3 * h + mlp)  # linear1: qkv and the MLP input
        + 4 * b * s * s * h  # attention over all heads
        + 2 * b * s * (h + mlp) * h  # linear2
    )
    assert count_flops(lambda: block(x, vec, torch.arange(s))) == expected


def test_latent_steps_cost_less_than_raw_steps_at_the_default_preset():
    model = {"hidden": 128, "heads": 4, "dual_blocks": 2, "single_blocks": 2, "cond_pool": (4, 4)}
    f = head_flops(model, cond_tokens=64, cond_channels=128, cond_grid=(8, 8), tokenizer=TokenizerConfig())
    assert f.latent_step < f.raw_step and f.latent_step_with_decoder < f.raw_step
    assert 0 < f.decoder < f.raw_step and 0 < f.reduction < 1
    raw10, lat10 = f.rollout(10)
    assert raw10 == 10 * f.raw_step and lat10 == 10 * f.latent_step + f.decoder
    assert math.isclose(f.reduction, 1 - (f.latent_step + f.decoder) / f.raw_step)
