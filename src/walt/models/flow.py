"""Rectified flow as in the WALT paper (t = 1 is data, t = 0 is noise; Epona's convention).

Training: t ~ U[0, 1], eps ~ N(0, I), z_t = (1 - t) eps + t z, and the network regresses the
velocity z - eps (plain MSE over tokens, channels and samples). Sampling: Euler from t = 0 to 1
on a uniform grid of N steps, z <- z + (1 / N) v(z, t). The loss object receives the network
(as a callable), so the same object trains raw-waypoint and latent planners.

The draws are keyed (``walt.utils.keyed_random``): t and eps of a sample depend only on
(seed, epoch, scene index), and the starting noise of a plan only on (sample seed, scene index),
so plans are reproducible whatever the batch or rank.

``PLAN_NOISE`` names a plan's starting noise: ``scene`` (the paper's fresh noise for every scene),
and, beyond the paper (ours), ``log`` (one noise for all scenes of a log, so two consecutive plans
of a log start from the same z_0 and differ only through their conditions, which is what NAVSIM's
extended comfort compares) or ``zero`` (z_0 = 0, the noise distribution's mode, for every scene: a
deterministic plan; experiments/results/ec_decomposition.md measures all three).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F

from walt.experiments import PLAN_NOISE
from walt.utils.keyed_random import KeyedRandom

Velocity = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (z_t (B, ...), t (B,)) -> v (B, ...)


class RectifiedFlow:
    def __init__(self, seed: int = 0, steps: int = 10):
        if steps < 1:
            raise ValueError("the sampler needs at least one step")
        self.steps = int(steps)
        self.t_random = KeyedRandom(seed, "flow_t")
        self.noise_random = KeyedRandom(seed, "flow_noise")

    # ------------------------------------------------------------------ training

    def draw(self, epoch: int, index: torch.Tensor, shape: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:
        """t (B,) ~ U(0, 1) and eps (B, *shape) ~ N(0, I), keyed per sample."""
        return self.t_random.uniform(epoch, index), self.noise_random.normal(epoch, index, shape)

    @staticmethod
    def interpolate(z: torch.Tensor, eps: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """z_t = (1 - t) eps + t z, t (B,) broadcast over the sample's dimensions."""
        t = t.to(z.dtype).reshape(-1, *([1] * (z.dim() - 1)))
        return (1 - t) * eps + t * z

    def training_pair(
        self, z: torch.Tensor, eps: torch.Tensor, t: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(z_t, t, target velocity z - eps), in z's dtype: what the network sees and regresses."""
        eps = eps.to(z)
        return self.interpolate(z, eps, t), t.to(z.dtype), z - eps

    def loss(self, velocity: Velocity, z: torch.Tensor, t: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """MSE between ``velocity(z_t, t)`` and the target z - eps."""
        z_t, t, target = self.training_pair(z, eps, t)
        return F.mse_loss(velocity(z_t, t), target)

    # ------------------------------------------------------------------ sampling

    def plan_noise(
        self, sample_seed: int, index: torch.Tensor, shape: tuple[int, ...], per: str = "scene"
    ) -> torch.Tensor:
        """The starting noise z_0 (B, *shape) of each plan, keyed by (sample seed, ``index``): the scene
        indices for ``per="scene"``, the log indices for ``per="log"``; zeros for ``per="zero"``."""
        if per not in PLAN_NOISE:
            raise ValueError(f"unknown plan noise {per!r}; expected one of {PLAN_NOISE}")
        if per == "zero":
            return torch.zeros(len(index), *shape, device=index.device)
        return KeyedRandom(sample_seed, "plan_noise" if per == "scene" else "plan_noise_log").normal(0, index, shape)

    @torch.no_grad()
    def sample(self, velocity: Velocity, z0: torch.Tensor, steps: int | None = None) -> torch.Tensor:
        """Euler from t = 0 (noise z0) to t = 1 on a uniform grid of ``steps`` (default: ``self.steps``)."""
        n = self.steps if steps is None else int(steps)
        z = z0
        dt = 1.0 / n
        for i in range(n):
            t = torch.full((z.shape[0],), i * dt, device=z.device, dtype=z.dtype)
            z = z + dt * velocity(z, t)
        return z
