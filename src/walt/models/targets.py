"""What the flow planner generates: raw waypoints or the latents of a frozen Stage 1 tokenizer.

Both are sequences of tokens standardised the same way (per channel, with train statistics kept
as buffers, so the planner checkpoint carries them), so an ablation compares representations,
not scalings:

- ``raw``: the 8 waypoints as 8 tokens of (x, y, yaw), metres and radians;
- ``latent``: z_A = [z_sem; z_rec] of the frozen tokenizer, K tokens of 32 channels, encoded
  without semantic masking and decoded back to waypoints after sampling.
"""

from __future__ import annotations

import torch
from torch import nn

from walt.experiments import TARGETS
from walt.models.tokenizer import TrajectoryTokenizer


class TrajectoryTarget(nn.Module):
    def __init__(self, kind: str, tokenizer: TrajectoryTokenizer | None = None, num_poses: int = 8):
        super().__init__()
        if kind not in TARGETS:
            raise ValueError(f"unknown planner target {kind!r}; expected one of {TARGETS}")
        if (kind == "latent") != (tokenizer is not None):
            raise ValueError("a latent target needs the Stage 1 tokenizer, a raw target none")
        self.kind = kind
        self.tokenizer = tokenizer
        if tokenizer is not None:
            tokenizer.requires_grad_(False).eval()
            self.num_tokens, self.channels = tokenizer.cfg.num_tokens, tokenizer.cfg.channels
        else:
            self.num_tokens, self.channels = num_poses, 3
        self.register_buffer("mean", torch.zeros(self.channels))
        self.register_buffer("std", torch.ones(self.channels))

    def train(self, mode: bool = True):
        super().train(mode)
        if self.tokenizer is not None:
            self.tokenizer.eval()  # frozen: always in eval mode
        return self

    @property
    def shape(self) -> tuple[int, int]:
        return self.num_tokens, self.channels

    @torch.no_grad()
    def _unstandardised(self, traj: torch.Tensor) -> torch.Tensor:
        if self.tokenizer is None:
            return traj
        z_sem, z_rec = self.tokenizer.encode(traj)
        return torch.cat([z_sem, z_rec], dim=-1)

    @torch.no_grad()
    def fit(self, trajectories: torch.Tensor, chunk: int = 4096) -> None:
        """Per-channel mean and std over the train split's (N, P, 3) trajectories and their tokens."""
        z = torch.cat([self._unstandardised(trajectories[i : i + chunk]) for i in range(0, len(trajectories), chunk)])
        flat = z.reshape(-1, self.channels).double()
        self.mean.copy_(flat.mean(0).to(self.mean.dtype))
        self.std.copy_(flat.std(0).clamp_min(1e-4).to(self.std.dtype))

    @torch.no_grad()
    def encode(self, traj: torch.Tensor) -> torch.Tensor:
        """(B, P, 3) waypoints -> standardised target tokens (B, L, C)."""
        return (self._unstandardised(traj) - self.mean) / self.std

    @torch.no_grad()
    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """Standardised tokens (B, L, C) -> (B, P, 3) waypoints."""
        z = z * self.std + self.mean
        return z if self.tokenizer is None else self.tokenizer.decode(z)
