"""FLOPs of the trajectory head: one denoising step for raw vs. latent generation (the paper's Table 4).

Counted with ``torch.utils.flop_counter.FlopCounterMode`` on the meta device (shapes only, nothing is
allocated) under the math attention backend: on CPU the default attention kernel has no FLOP
formula and counts zero, and ``nn.TransformerEncoder`` in eval mode takes a fused path that counts
nothing at all. A multiply-add is 2 FLOPs; norms, activations and additions are not counted. The
frozen world model is excluded: its tokens enter as an input.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import torch
from hydra.utils import instantiate
from torch.nn.attention import SDPBackend, sdpa_kernel
from torch.utils.flop_counter import FlopCounterMode

from walt.models.planner import PlannerConfig, TrajDiT
from walt.models.tokenizer import TokenizerConfig, TrajectoryTokenizer, tokenizer_config


def count_flops(fn: Callable[[], object]) -> int:
    """FLOPs of one call of ``fn`` (forward only, no autograd, math attention backend)."""
    with torch.no_grad(), sdpa_kernel(SDPBackend.MATH), FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


@dataclass(frozen=True)
class HeadFlops:
    raw_step: int  # one denoiser call on 8 raw waypoint tokens
    latent_step: int  # one denoiser call on K latent tokens
    decoder: int  # one pass of the tokenizer's decoder (once per plan)
    condition: int  # the part of each step that only projects the condition (cacheable across steps)

    @property
    def latent_step_with_decoder(self) -> int:
        return self.latent_step + self.decoder

    @property
    def reduction(self) -> float:
        """1 - (latent step + decoder) / raw step, the paper's 30.5% figure."""
        return 1.0 - self.latent_step_with_decoder / self.raw_step

    def rollout(self, steps: int) -> tuple[int, int]:
        """(raw, latent) FLOPs of an N-step plan: N F_step (+ F_dec for the latent)."""
        return steps * self.raw_step, steps * self.latent_step + self.decoder


def head_flops(
    model: dict,
    cond_tokens: int,
    cond_channels: int,
    cond_grid: tuple[int, int] | None,
    tokenizer: TokenizerConfig,
    num_poses: int = 8,
) -> HeadFlops:
    """Per-sample FLOPs of the planner (``model``: its config, ``_target_`` and arguments, as
    ``planner.model``; without ``_target_``, ``TrajDiT``) for both targets."""
    model = {"_target_": f"{TrajDiT.__module__}.{TrajDiT.__qualname__}"} | dict(model)
    with torch.device("meta"):
        common = dict(model, cond_channels=cond_channels, cond_grid=cond_grid)
        raw = instantiate(common, num_tokens=num_poses, in_channels=3).eval()
        latent = instantiate(common, num_tokens=tokenizer.num_tokens, in_channels=tokenizer.channels).eval()
        tok = TrajectoryTokenizer(tokenizer).eval()
        t = torch.empty(1)
        wm = torch.empty(1, cond_tokens, cond_channels)
        ego = torch.empty(1, raw.cfg.ego_channels) if raw.cfg.ego_channels else None
        z_raw = torch.empty(1, num_poses, 3)
        z_lat = torch.empty(1, tokenizer.num_tokens, tokenizer.channels)
        return HeadFlops(
            raw_step=count_flops(lambda: raw(z_raw, t, wm, ego)),
            latent_step=count_flops(lambda: latent(z_lat, t, wm, ego)),
            decoder=count_flops(lambda: tok.decode(z_lat)),
            condition=count_flops(lambda: raw.encode_condition(wm, ego)),
        )


# ------------------------------------------------------------------------------ condition budgets

# Named condition budgets for the FLOPs table (experiments/diagnostics/flops_budget.py): Hydra overrides
# of the shipped `train` config, whose planner and tokenizer are counted on its world model's token grid.
# "paper" is ours, beyond the paper, which gives GFLOPs (297.47 raw -> 206.88 latent, -30.5%) but no token
# counts: dropping 6 of 8 trajectory tokens saves 30.5% when what does not shrink costs about 12 trajectory
# tokens, so the condition grid is pooled to 3 x 3 (+ the ego token: 10 tokens; with the time modulation and
# the decoder 11.1, the paper's 11.7: experiments/results/flops_budget.md), and the tokenizer takes the tiny
# preset's shape (hidden 32, 1 layer) so that its decoder is small next to a step, as at the paper's width.
# It is a FLOPs preset, not a training one: the planner refuses to pool the default world model's 8 x 8 grid
# to 3 x 3 (cond_pool must divide the grid); a world model with a 6 x 6, 9 x 9 or 12 x 12 grid can train it.
BUDGETS: dict[str, dict[str, object]] = {
    "default": {},
    "paper": {
        "planner.model.cond_pool": [3, 3],
        "tokenizer.model.hidden": 32,
        "tokenizer.model.depth": 1,
        "tokenizer.model.heads": 2,
    },
}


@dataclass(frozen=True)
class BudgetFlops:
    flops: HeadFlops
    cond_grid: tuple[int, int]  # the grid the planner's blocks see (after cond_pool)
    cond_tokens: int  # condition tokens the blocks see: that grid plus the ego token
    steps: int  # planner.flow.steps
    overrides: tuple[str, ...]  # the Hydra overrides counted


def budget_overrides(budget: Mapping[str, object]) -> tuple[str, ...]:
    """``{"planner.model.cond_pool": [3, 3]}`` -> ``("planner.model.cond_pool=[3, 3]",)``."""
    return tuple(f"{k}={v if isinstance(v, str) else json.dumps(v)}" for k, v in budget.items())


def budget_flops(budget: Mapping[str, object]) -> BudgetFlops:
    """``head_flops`` of the planner and tokenizer of the ``train`` config with ``budget``'s overrides, on the
    embedded world model's token grid. The average pooling (``cond_pool``) has no multiply-adds and the
    condition's projection follows it, so the planner is counted on the pooled grid fed directly: the same
    count, also for a pooled size the planner's divisibility check refuses (8 x 8 -> 3 x 3)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from walt._conf import config_dir

    overrides = budget_overrides(budget)
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose("train", overrides=list(overrides))
    if cfg.world_model.kind != "embedded":
        raise ValueError(f"budget_flops counts on the embedded world model's grid, not world_model={cfg.world_model}")
    side, channels = int(cfg.world_model.model.grid), int(cfg.world_model.model.d_model)
    model = OmegaConf.to_container(cfg.planner.model, resolve=True)
    pool = model.pop("cond_pool", None)
    grid = (int(pool[0]), int(pool[1])) if pool is not None else (side, side)
    model["cond_pool"] = None
    fields = {k: v for k, v in model.items() if k != "_target_"}
    shape = PlannerConfig(num_tokens=8, in_channels=3, cond_channels=channels, cond_grid=grid, **fields)
    tok = tokenizer_config(OmegaConf.to_container(cfg.tokenizer.model, resolve=True))
    return BudgetFlops(
        flops=head_flops(model, grid[0] * grid[1], channels, grid, tok),
        cond_grid=grid,
        cond_tokens=int(shape.num_cond_tokens),
        steps=int(cfg.planner.flow.steps),
        overrides=overrides,
    )
