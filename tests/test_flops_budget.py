"""FLOPs at the paper's token budget, with known answers: the budgets' condition tokens, a pooled grid
costing what the pooled grid fed directly costs, the condition's and the attention's share per condition
token by hand, and the latent/raw ratio moving toward the paper's as the condition budget shrinks."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from walt.analysis.flops import BUDGETS, budget_flops, budget_overrides, head_flops
from walt.models.tokenizer import TokenizerConfig

TINY = {"hidden": 32, "heads": 2, "dual_blocks": 1, "single_blocks": 1, "ego_channels": 8}
TINY_TOKENIZER = TokenizerConfig(hidden=32, depth=1, heads=2)
DEFAULT = {"hidden": 128, "heads": 4, "dual_blocks": 2, "single_blocks": 2, "ego_channels": 8}
PAPER_RATIO = 206.88 / 297.47  # latent (step + decoder) / raw, the paper's Table 4
SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "diagnostics" / "flops_budget.py"


def _on(grid, model=TINY, tokenizer=TINY_TOKENIZER, d_w=8, pool=None):
    """head_flops of ``model`` on an (h, w) grid of d_w-channel tokens, average-pooled to ``pool``."""
    return head_flops(dict(model, cond_pool=pool), grid[0] * grid[1], d_w, grid, tokenizer)


@pytest.fixture(scope="module")
def budgets():
    return {name: budget_flops(overrides) for name, overrides in BUDGETS.items()}


def test_the_paper_budget_is_a_3x3_grid_plus_the_ego_token(budgets):
    paper, default = budgets["paper"], budgets["default"]
    assert paper.cond_grid == (3, 3) and paper.cond_tokens == 9 + 1
    assert default.cond_grid == (4, 4) and default.cond_tokens == 16 + 1  # the shipped cond_pool on 8 x 8
    assert paper.steps == default.steps == 10  # planner.flow.steps
    assert "planner.model.cond_pool=[3, 3]" in paper.overrides and default.overrides == ()
    assert budget_overrides({"a.b": None, "c": "x", "d": [1, 2]}) == ("a.b=null", "c=x", "d=[1, 2]")


def test_a_pooled_grid_costs_what_the_pooled_grid_fed_directly_costs():
    pooled = _on((6, 6), pool=(3, 3))
    assert pooled == _on((3, 3))  # every field: raw, latent, decoder, condition
    assert _on((6, 6)).raw_step > pooled.raw_step  # the pooling is applied: 36 tokens cost more than 9


@pytest.mark.parametrize("grid", [(1, 1), (2, 2), (3, 3), (4, 4), (2, 4)])
def test_the_condition_costs_one_projection_per_condition_token(grid):
    hidden, d_w, ego = TINY["hidden"], 8, TINY["ego_channels"]
    # (h w) tokens of d_w channels and the ego status projected to H; the positional embedding is an addition
    assert _on(grid, d_w=d_w).condition == 2 * hidden * (grid[0] * grid[1] * d_w + ego)


def test_each_condition_token_widens_the_raw_latent_gap_by_its_attention_to_six_more_tokens():
    # the linear layers of a token do not depend on the other tokens, so raw - latent changes with M only
    # through attention, 4 S^2 H per block: 4 H ((8 + M + 1)^2 - (2 + M + 1)^2 - (8 + M)^2 + (2 + M)^2) = 48 H
    blocks = TINY["dual_blocks"] + TINY["single_blocks"]
    gaps = [(f.raw_step - f.latent_step) for f in (_on((1, m)) for m in range(1, 6))]
    assert [b - a for a, b in zip(gaps, gaps[1:], strict=False)] == [48 * TINY["hidden"] * blocks] * 4


def test_the_saving_grows_as_the_condition_budget_shrinks():
    tokenizer = TokenizerConfig()
    by_side = {s: _on((8, 8), model=DEFAULT, tokenizer=tokenizer, d_w=128, pool=(s, s)) for s in (8, 4, 2, 1)}
    reductions = [by_side[s].reduction for s in (8, 4, 2, 1)]
    assert reductions == sorted(reductions) and len(set(reductions)) == 4
    without = [1 - by_side[s].latent_step / by_side[s].raw_step for s in (8, 4, 2, 1)]
    assert without == sorted(without) and all(w > r for w, r in zip(without, reductions, strict=True))


def test_the_paper_budget_comes_near_the_papers_ratio_and_the_default_does_not(budgets):
    paper, default = budgets["paper"].flops, budgets["default"].flops
    ratio = {k: f.latent_step_with_decoder / f.raw_step for k, f in (("paper", paper), ("default", default))}
    assert abs(ratio["paper"] - PAPER_RATIO) < abs(ratio["default"] - PAPER_RATIO)
    assert abs(ratio["paper"] - PAPER_RATIO) < 0.02 and abs(ratio["default"] - PAPER_RATIO) > 0.1
    assert paper.reduction > default.reduction
    assert paper.decoder < 0.02 * paper.raw_step < default.decoder  # the decoder is small next to a step
    raw10, latent10 = paper.rollout(10)
    assert (raw10, latent10) == (10 * paper.raw_step, 10 * paper.latent_step + paper.decoder)


def test_the_table_script_writes_both_tables(tmp_path):
    spec = importlib.util.spec_from_file_location("flops_budget", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.equivalents(297.47, 206.88) == pytest.approx(11.70, abs=0.01)  # "about 12"
    assert module.equivalents(8 + 10.0, 2 + 10.0) == pytest.approx(10.0)  # 10 tokens that do not shrink
    text = module.render(["paper"], [1, 10], "cmd")
    assert "| paper | 3 x 3 + 1 = 10 |" in text and "| paper | 10 |" in text and "| the paper (GFLOPs) |" in text
