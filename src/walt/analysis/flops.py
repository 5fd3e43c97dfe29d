"""FLOPs of the trajectory head: one denoising step for raw vs. latent generation (the paper's Table 4).

Counted with ``torch.utils.flop_counter.FlopCounterMode`` on the meta device (shapes only, nothing is
allocated) under the math attention backend: on CPU the default attention kernel has no FLOP
formula and counts zero, and ``nn.TransformerEncoder`` in eval mode takes a fused path that counts
nothing at all. A multiply-add is 2 FLOPs; norms, activations and additions are not counted. The
frozen world model is excluded: its tokens enter as an input.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from hydra.utils import instantiate
from torch.nn.attention import SDPBackend, sdpa_kernel
from torch.utils.flop_counter import FlopCounterMode

from walt.models.planner import TrajDiT
from walt.models.tokenizer import TokenizerConfig, TrajectoryTokenizer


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
