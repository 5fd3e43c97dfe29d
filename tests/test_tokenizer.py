"""Stage 1: tokenizer, L_WALT (fast S, DDP exactness), JEPA windows, SIGReg, masking, reconstruction."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from walt.models.alignment import WALTAlignment, retrieval_accuracy, token_pair_similarity
from walt.models.jepa import JEPATrajTerm, gaussian_expectation, random_directions, sigreg, sigreg_global, windows
from walt.models.objectives import TokenizerObjective
from walt.models.terms import TermContext
from walt.models.tokenizer import TokenizerConfig, TrajectoryTokenizer, load_tokenizer
from walt.tasks.tokenizer import trajectory_errors

from helpers import copy_upstream, walt_train

# ---------------------------------------------------------------------------------------------- L_WALT


def test_fast_similarity_equals_the_mean_over_token_pairs():
    g = torch.Generator().manual_seed(0)
    student = torch.randn(5, 2, 16, generator=g, dtype=torch.float64)
    teacher = torch.randn(7, 64, 16, generator=g, dtype=torch.float64)
    u = student / student.norm(dim=-1, keepdim=True)
    h = teacher / teacher.norm(dim=-1, keepdim=True)
    naive = torch.einsum("ikd,jld->ij", u, h) / (2 * 64)
    fast = token_pair_similarity(student.double(), teacher.double())
    # the fast path works in float32, as training does
    torch.testing.assert_close(fast.double(), naive, rtol=0, atol=1e-6)
    torch.testing.assert_close(
        token_pair_similarity(student, teacher).double(),
        torch.einsum("ikd,jld->ij", u.float(), h.float()).double() / 128,
        atol=1e-6,
        rtol=0,
    )


def test_alpha_is_clamped_and_retrieval_excludes_same_log_neighbours():
    align = WALTAlignment(4, 8)
    assert align.logit_scale.exp().item() == pytest.approx(1 / 0.07)
    with torch.no_grad():
        align.logit_scale.fill_(9.0)
    align.clamp_()
    assert align.logit_scale.item() == pytest.approx(math.log(100.0))
    u = torch.tensor([[1.0, 0, 0, 0], [1.0, 0.05, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])  # trajectory 1 ~ trajectory 0
    h = torch.tensor([[1.0, 0, 0, 0], [0.9, 0.1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    acc = retrieval_accuracy(u, h, groups=torch.tensor([0, 0, 1, 2]), ks=(1,))
    assert acc["top1"] == pytest.approx(0.75)  # trajectory 1 retrieves scene 0 first
    assert acc["top1_other_logs"] == pytest.approx(1.0)  # scene 0 is a same-log neighbour: not a candidate


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _inputs():
    g = torch.Generator().manual_seed(1)
    return {
        "z": torch.randn(8, 2, 6, generator=g, dtype=torch.float64),
        "teacher": torch.randn(8, 5, 10, generator=g, dtype=torch.float64),
        "x": torch.randn(12, 5, generator=g, dtype=torch.float64),
    }


def _models():
    torch.manual_seed(0)
    align = WALTAlignment(6, 10, hidden=8).double()
    lin = torch.nn.Linear(5, 4, bias=False).double()
    return align, lin


def _losses(align, lin, data, rows, dirs, distributed):
    out = align(data["z"][rows["walt"]], data["teacher"][rows["walt"]])
    z = lin(data["x"][rows["sig"]])
    sig = sigreg_global(z, dirs) if distributed else sigreg(z, dirs)
    return {"s2t": out["student_to_teacher"], "t2s": out["teacher_to_student"], "walt": out["loss"], "sigreg": sig}


def _grads(losses, align, lin, name):
    params = list(align.parameters()) + list(lin.parameters())
    return torch.autograd.grad(losses[name], params, allow_unused=True, retain_graph=True)


def _ddp_worker(rank, world, port, out_dir):
    import torch.distributed as dist

    os.environ["MASTER_ADDR"], os.environ["MASTER_PORT"] = "127.0.0.1", str(port)
    dist.init_process_group("gloo", rank=rank, world_size=world)
    data, (align, lin) = _inputs(), _models()
    dirs = random_directions(4, 16, torch.Generator().manual_seed(5)).double()
    rows = {"walt": slice(rank * 4, rank * 4 + 4), "sig": slice(rank * 6, rank * 6 + 6)}
    losses = _losses(align, lin, data, rows, dirs, distributed=True)
    result = {}
    for name in losses:
        grads = []
        for g in _grads(losses, align, lin, name):
            g = torch.zeros(1, dtype=torch.float64) if g is None else g.clone()
            dist.all_reduce(g)
            grads.append(g / world)  # what DDP does with parameter gradients
        result[name] = grads
    if rank == 0:
        torch.save(result, Path(out_dir) / "ddp.pt")
    dist.destroy_process_group()


@pytest.mark.slow
def test_ddp_gradients_equal_the_single_process_gradients(tmp_path):
    mp.spawn(_ddp_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
    ddp = torch.load(tmp_path / "ddp.pt", weights_only=True)
    data, (align, lin) = _inputs(), _models()
    dirs = random_directions(4, 16, torch.Generator().manual_seed(5)).double()
    losses = _losses(align, lin, data, {"walt": slice(None), "sig": slice(None)}, dirs, distributed=False)
    for name in ("s2t", "t2s", "walt", "sigreg"):
        for got, want in zip(ddp[name], _grads(losses, align, lin, name), strict=True):
            want = torch.zeros(1, dtype=torch.float64) if want is None else want
            torch.testing.assert_close(got.reshape(want.shape), want, rtol=1e-10, atol=1e-12)
    assert any(g.abs().sum() > 0 for g in ddp["walt"]) and any(g.abs().sum() > 0 for g in ddp["sigreg"])


# ---------------------------------------------------------------------------------------------- SIGReg


def test_sigreg_known_values():
    dirs = random_directions(16, 256, torch.Generator().manual_seed(0)).double()
    torch.manual_seed(1)
    gauss = torch.tensor([float(sigreg(torch.randn(256, 16, dtype=torch.float64), dirs)) for _ in range(300)])
    assert gaussian_expectation() == pytest.approx(1.0525, abs=1e-3)  # sum_j w_j (1 - exp(-t_j^2)), 17 knots
    assert float(gauss.mean()) == pytest.approx(gaussian_expectation(), rel=0.04)
    z = torch.randn(256, 16, dtype=torch.float64)
    assert float(sigreg(0.01 * z, dirs)) > 50 * gaussian_expectation()  # collapsed
    assert float(sigreg(z + 2.0, dirs)) > 50 * gaussian_expectation()  # shifted
    perm = torch.randperm(256)
    torch.testing.assert_close(sigreg(z[perm], dirs), sigreg(z, dirs), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(sigreg_global(z, dirs), sigreg(z, dirs), rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------------------------- JEPA windows


def test_windows_of_a_straight_constant_speed_drive():
    v = 8.0
    t = 0.5 * np.arange(-3, 11)  # -1.5 ... 5.0 s
    poses = torch.tensor(np.stack([v * t, np.zeros_like(t), np.zeros_like(t)], -1), dtype=torch.float32)
    poses = poses[None].repeat(6, 1, 1)
    got = windows(poses, torch.arange(6))
    want = torch.tensor([[v * 0.5 * (k + 1), 0.0, 0.0] for k in range(8)])
    for w in got:
        torch.testing.assert_close(w, want, rtol=0, atol=1e-5)


def test_windows_are_in_the_anchors_frame():
    # a left turn at constant speed on a circle: every window is the same arc seen from its anchor
    r, v = 20.0, 5.0
    phi = v * 0.5 * np.arange(14) / r
    poses = torch.tensor(np.stack([r * np.sin(phi), r * (1 - np.cos(phi)), phi], -1), dtype=torch.float64)[None]
    w0, w3 = windows(poses, torch.tensor([0])), windows(poses, torch.tensor([3]))
    torch.testing.assert_close(w0, w3, rtol=0, atol=1e-9)


def _jepa_term() -> JEPATrajTerm:
    settings = {"slices": 8, "predictor": {"hidden": 16, "depth": 1, "heads": 2}}
    context = TermContext(TokenizerConfig(hidden=16, depth=1, heads=2), seed=3, global_batch=256)
    return JEPATrajTerm(context, **settings)


def test_jepa_offsets_and_anchors_stay_in_range():
    term = _jepa_term()
    assert term.sigreg_weight == pytest.approx(5e-4 * 128 / 256)
    batch = {"scene_idx": torch.arange(2000), "history": torch.zeros(2000, 4, 3), "future": torch.zeros(2000, 10, 3)}
    early, late, offset = term.windows(batch, epoch=0)
    assert early.shape == late.shape == (2000, 8, 3)
    assert set(offset.tolist()) == {1, 2, 3, 4, 5}


# ---------------------------------------------------------------------------------------------- tokenizer


def _smooth_trajectories(n, seed=0):
    rng = np.random.default_rng(seed)
    t = 0.5 * np.arange(1, 9)
    v, a, k = rng.uniform(0, 15, n), rng.uniform(-2, 2, n), rng.uniform(-0.05, 0.05, n)
    s = np.clip(v[:, None] * t + 0.5 * a[:, None] * t**2, 0, None)
    h = k[:, None] * s
    x = np.where(np.abs(k[:, None]) > 1e-6, np.sin(h) / np.where(k == 0, 1, k)[:, None], s)
    y = np.where(np.abs(k[:, None]) > 1e-6, (1 - np.cos(h)) / np.where(k == 0, 1, k)[:, None], 0 * s)
    return torch.tensor(np.stack([x, y, h], -1), dtype=torch.float32)


def test_semantic_masking_only_before_decoding():
    objective = TokenizerObjective(p_sem=0.5, seed=3)
    mask = objective.mask_random.bernoulli(0.5, 0, torch.arange(20000))
    assert abs(float(mask.double().mean()) - 0.5) < 0.02
    tok = TrajectoryTokenizer(TokenizerConfig(hidden=16, depth=1, heads=2, p_sem=0.5))
    traj = _smooth_trajectories(6)
    everything = torch.ones(6, dtype=torch.bool)
    out = tok(traj, everything)
    z_sem, z_rec = tok.encode(traj)
    torch.testing.assert_close(out["z_sem"], z_sem)  # alignment and JEPA see the unmasked z_sem
    torch.testing.assert_close(out["z_a"], torch.cat([z_sem, z_rec], -1))
    torch.testing.assert_close(out["recon_n"], tok.decode_normalized(torch.cat([0 * z_sem, z_rec], -1)))
    torch.testing.assert_close(tok(traj)["recon_n"], tok.decode_normalized(torch.cat([z_sem, z_rec], -1)))


def test_a_short_training_reconstructs():
    torch.manual_seed(0)
    train = _smooth_trajectories(512)
    tok = TrajectoryTokenizer(TokenizerConfig(hidden=32, depth=1, heads=2))
    tok.set_normalization(train)
    with torch.no_grad():
        before = float(trajectory_errors(tok.decode(tok(train)["z_a"]), train)["ade"])
    opt = torch.optim.AdamW(tok.parameters(), lr=2e-3)
    for _ in range(300):
        batch = train[torch.randint(0, 512, (64,))]
        loss = (tok(batch)["recon_n"] - tok.normalize(batch)).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        errors = trajectory_errors(tok.decode(tok(train)["z_a"]), train)
    assert before > 3.0 and float(errors["ade"]) < 1.5, (before, errors)  # reaches about 0.85 m


# ---------------------------------------------------------------------------------------------- the stage


def _tokenizer_entry(root: Path, objective: str) -> Path:
    (entry,) = [
        p
        for p in (root / "walt-outputs" / "store" / "tokenizer").iterdir()
        if p.is_dir()
        and not p.name.endswith(".partial")
        and json.loads((p / "metrics.json").read_text())["objective"] == objective
    ]
    return entry


@pytest.mark.slow
@pytest.mark.parametrize("experiment", ["walt", "jepa"])
def test_stage_1_from_the_command_line(experiment, pipeline, chain, tmp_path):
    """walt in one process, jepa in two spawned DDP processes (gloo), whose losses are the one-process jepa's:
    the same global batches and keyed draws, SIGReg's statistics summed over the ranks. The trainer is not part
    of a stage's key, so the DDP run gets a store of its own: in the shared one it would reuse a tokenizer
    another test trained."""
    root, _ = pipeline
    single = Path(json.loads((chain(experiment) / "stages.json").read_text())["stages"]["tokenizer"]["path"])
    entry = single
    if experiment == "jepa":
        copy_upstream(root, tmp_path / "walt-outputs" / "store")
        out = walt_train(tmp_path, f"experiment={experiment}", "stage=tokenizer", "trainer=ddp_cpu", process=True)
        assert "MEMBER: 2/2" in out.stdout + out.stderr  # Lightning's line of the second rank's process group
        entry = _tokenizer_entry(tmp_path, experiment)  # its own store's one tokenizer
        assert entry.name == single.name  # the same key
        one, two = (json.loads((e / "metrics.json").read_text())["metrics"] for e in (single, entry))
        for key in ("train/loss", "train/rec", "train/sigreg", "train/jepa_pred", "val/rec", "val/ade"):
            assert two[key] == pytest.approx(one[key], rel=1e-4, abs=1e-6), key
    metrics = json.loads((entry / "metrics.json").read_text())["metrics"]
    tok = load_tokenizer(entry / "tokenizer.pt")
    assert tok.cfg.num_tokens == 2 and tok.cfg.sem_channels == 24 and float(tok.std.min()) > 0
    assert metrics["val/ade"] > 0 and "val/heading_deg" in metrics
    if experiment == "walt":
        assert 1.0 <= metrics["val/alpha"] <= 100.0 and 0 <= metrics["val/retrieval_top1"] <= 1
    else:
        assert metrics["train/sigreg"] > 0 and metrics["train/jepa_pred"] > 0


@pytest.mark.slow
def test_stage_1_resumes_a_build_interrupted_after_its_last_epoch(tiny_root, chain):
    """The checkpoint of the last epoch is there but nothing after it: the rerun validates it again."""
    root = tiny_root
    entry = Path(json.loads((chain("walt") / "stages.json").read_text())["stages"]["tokenizer"]["path"])
    before = json.loads((entry / "metrics.json").read_text())["metrics"]
    partial = entry.with_name(entry.name + ".partial")
    entry.rename(partial)
    for name in ("metrics.json", "tokenizer.pt", "stage.json"):
        (partial / name).unlink()
    walt_train(root, "experiment=walt")
    after = json.loads((entry / "metrics.json").read_text())["metrics"]
    assert (entry / "tokenizer.pt").is_file() and not partial.exists()
    for key in ("val/ade", "val/fde", "val/rec", "val/retrieval_top1"):
        assert after[key] == pytest.approx(before[key], rel=1e-6), key


def test_the_tokens_it_aligns_to_key_the_walt_tokenizer(tmp_path):
    """walt's Stage 1 reads the token store: how its tokens are stored (pooled, their dtype) keys it, as
    it keys the planner; ae's never reads tokens and keeps its key."""
    from hydra import compose, initialize_config_dir

    from walt._conf import config_dir
    from walt.stages.tokenizer import tokenizer_entry

    def entry(*overrides: str):
        with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
            cfg = compose("train", overrides=[f"paths.root={tmp_path}", "scale=tiny", *overrides])
        return tokenizer_entry(str(tmp_path), cfg)

    walt, pooled = entry("experiment=walt"), entry("experiment=walt", "tokens.pool=mean")
    assert walt.hash != pooled.hash and walt.inputs.keys() == {"tokens"}
    assert entry("experiment=ae").hash == entry("experiment=ae", "tokens.pool=mean").hash
