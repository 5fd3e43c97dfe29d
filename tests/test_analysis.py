"""Representation analysis with known answers: similarity statistics, self-pairs, class means, figures."""

from __future__ import annotations

import numpy as np
import pytest

from walt.analysis.representation import figure, normalized, similarity_stats

CLASSES = ("a", "b", "c")


def test_identical_vectors_within_a_class_have_similarity_one():
    x = np.array([[1.0, 0.0]] * 3 + [[0.0, 2.0]] * 2 + [[-3.0, 0.0]] * 2)
    y = np.array([0, 0, 0, 1, 1, 2, 2])
    s = similarity_stats(x, y, CLASSES)
    assert np.allclose(s.within, 1.0) and len(s.within) == 3 + 1 + 1  # C(3,2) + C(2,2) + C(2,2): no self-pairs
    assert len(s.between) == 21 - 5
    assert s.class_means[0, 1] == pytest.approx(0.0) and s.class_means[0, 2] == pytest.approx(-1.0)
    assert np.allclose(np.diag(s.class_means), 1.0) and s.separation == pytest.approx(1.0 - s.between_mean)
    assert s.counts.tolist() == [3, 2, 2]


def test_self_pairs_are_excluded_and_other_is_left_out():
    x = np.array([[1.0, 0.0], [0.0, 1.0], [5.0, 5.0]])
    y = np.array([0, 0, -1])  # the third sample is "other"
    s = similarity_stats(x, y, CLASSES)
    assert s.within.tolist() == [0.0]  # only the pair (0, 1); never a sample with itself
    assert len(s.between) == 0 and s.class_means[0, 0] == pytest.approx(0.0)
    assert np.isnan(s.class_means[1, 1])  # an empty class


def test_token_grid_puts_token_ij_where_the_world_models_grid_says():
    import torch

    from walt.analysis.correspondence import correspondence, token_grid
    from walt.world_model.model import BevEncoder, WorldModelConfig

    # the world model flattens its (g, g) feature map row-major: token i is cell (i // g, i % g)
    cfg = WorldModelConfig(width=4, d_model=16, layers=1, heads=2)
    enc = BevEncoder(cfg).eval()
    fmap = enc.proj(enc.convs(torch.randn(1, cfg.in_channels, 64, 64)))  # (1, D, 8, 8)
    tokens = fmap.flatten(2).transpose(1, 2)[0].detach().numpy()  # (64, D), as BevEncoder.forward
    grid = token_grid(tokens.T, (8, 8))  # (D, 8, 8)
    assert np.allclose(grid, fmap[0].detach().numpy())
    assert token_grid(np.arange(64), (8, 8))[2, 3] == 2 * 8 + 3
    with pytest.raises(ValueError, match="do not fill"):
        token_grid(np.arange(60), (8, 8))
    # correspondence: mean over trajectory tokens of the cosine to each world-model token
    proj = torch.tensor([[[1.0, 0.0], [0.0, 1.0]]])
    wm = torch.tensor([[[2.0, 0.0], [0.0, -3.0], [1.0, 1.0]]])
    assert torch.allclose(correspondence(proj, wm), torch.tensor([[0.5, -0.5, 2**0.5 / 2]]))


def test_normalised_rows():
    v = normalized(np.array([[[3.0, 4.0]], [[0.0, 0.0]]]))
    assert np.allclose(v, [[0.6, 0.8], [0.0, 0.0]])


def test_the_figure_is_drawn(tmp_path):
    rng = np.random.default_rng(0)
    y = np.repeat(np.arange(3), 20)
    x = rng.normal(size=(60, 8)) + 3 * np.eye(8)[y]
    fig, stats = figure({"raw": (x, y), "noise": (rng.normal(size=(60, 8)), y)}, CLASSES)
    path = tmp_path / "fig.png"
    fig.savefig(path, dpi=60)
    assert path.stat().st_size > 10_000
    assert stats["raw"].separation > stats["noise"].separation + 0.3


@pytest.mark.slow
def test_walt_analyze_on_a_tiny_run(tiny_root, chain):
    import json

    from helpers import run_cli

    root = tiny_root
    chain("walt")
    logs = root / "walt-outputs" / "logs"
    out = run_cli(root, "walt-analyze", str(logs), "--samples", "100")
    assert out.returncode == 0, out.stderr[-3000:]
    png = logs / "analysis" / "representation.png"
    assert png.stat().st_size > 10_000 and (logs / "analysis" / "representation.md").read_text().count("|") > 10
    stats = json.loads((logs / "analysis" / "representation.json").read_text())
    assert {"raw waypoints", "walt z_sem"} <= set(stats) and stats["samples"] > 10
    assert any((logs / "analysis" / "tb").iterdir())
    for name in ("plans.png", "correspondence.png"):
        assert (logs / "analysis" / name).stat().st_size > 3_000, name
        assert f"]({name})" in (logs / "analysis" / "README.md").read_text()


def test_cases_are_distinct_scenes():
    from walt.analysis.correspondence import pick_cases
    from walt.data.behavior import CLASS_INDEX

    behavior = np.array([CLASS_INDEX["right_turn"], CLASS_INDEX["right_turn"], CLASS_INDEX["straight"], 0])
    braking = np.array([True, False, False, False])
    curve = np.array([False, False, False, True])
    cases = pick_cases(behavior, braking, curve)
    assert cases == {"braking": 0, "straight": 2, "turn": 1, "curve": 3}
