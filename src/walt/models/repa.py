"""REPA-Traj: align the planner's trajectory stream with a frozen trajectory representation.

REPA (Yu et al., "Representation Alignment for Generation", ICLR 2025) projects intermediate
diffusion-transformer features with an MLP and maximises their cosine similarity with a frozen
encoder's features of the clean input. REPA-Traj (WALT paper, §Trajectory-Only Representation
Analysis) takes the raw planner's trajectory stream after the last dual-stream block, groups the
8 waypoint states into K = 2 groups of 4 consecutive tokens, concatenates each group (4 H),
projects it to the 24 semantic channels and compares it with stop-gradient z_sem of the frozen
JEPA-Traj tokenizer on the ground-truth trajectory: loss = mean over tokens and samples of 1 - cos.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class REPAConfig:
    """REPA-Traj's settings (``planner.repa``, present for the repa objective only)."""

    weight: float = 0.1  # (paper)
    hidden: int = 512  # projector MLP width (2048 in REPA)

    def __post_init__(self) -> None:
        if not self.weight > 0:
            raise ValueError(f"weight={self.weight}: must be > 0 (without REPA-Traj: planner/objective=flow)")
        if self.hidden < 1:
            raise ValueError(f"hidden={self.hidden}: must be >= 1")


def group_tokens(hidden: torch.Tensor, groups: int) -> torch.Tensor:
    """(B, L, H) -> (B, groups, (L / groups) H): consecutive tokens concatenated, in order."""
    b, n, h = hidden.shape
    if n % groups:
        raise ValueError(f"{n} trajectory tokens do not split into {groups} groups")
    return hidden.reshape(b, groups, (n // groups) * h)


class REPAProjector(nn.Module):
    """REPA's three-layer SiLU MLP, applied per group (REPA uses hidden = 2048; walt's width is planner.repa.hidden)."""

    def __init__(self, in_channels: int, out_channels: int, hidden: int):
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(in_channels, hidden),
            nn.SiLU(),
            nn.Linear(hidden, hidden),
            nn.SiLU(),
            nn.Linear(hidden, out_channels),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mlp(x)


def repa_loss(projected: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean of 1 - cos over tokens and samples; the target is detached (stop-gradient)."""
    return (1.0 - F.cosine_similarity(projected, target.detach(), dim=-1, eps=1e-6)).mean()
