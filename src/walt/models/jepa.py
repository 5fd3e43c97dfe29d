"""JEPA-Traj: predict the semantic tokens of a later sub-trajectory from an earlier, overlapping one.

Windows are "the 8 poses after an anchor, in the anchor's frame"; anchors are logged poses of
the scene (14 poses at -1.5 ... 5.0 s give anchors at -1.5 ... +1.0 s). A predictor conditioned on
the anchor offset Delta (adaLN-zero, as LeWorldModel conditions its predictor on actions) maps
the earlier window's z_sem to the later one's; l2 loss, no stop-gradient, no EMA. SIGReg keeps
the embeddings from collapsing: the Epps-Pulley statistic of random 1-D projections against
N(0, 1) (LeJEPA; Balestriero & LeCun 2025; used by LeWorldModel, Maes et al. 2026).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from walt.models.distributed import all_reduce_sum_grad, world
from walt.models.terms import LossTerm, TermContext, TermResult
from walt.utils.keyed_random import KeyedRandom, keyed_generator

NUM_ANCHORS = 6  # anchors at pose indices 0 ... 5 of the 14 (t = -1.5 ... +1.0 s)
WINDOW = 8


def scene_poses(history: torch.Tensor, future: torch.Tensor) -> torch.Tensor:
    """(B, 4, 3) history and (B, 10, 3) future (current frame) -> (B, 14, 3) poses at -1.5 ... 5.0 s."""
    return torch.cat([history, future], dim=1)


def windows(poses: torch.Tensor, anchors: torch.Tensor, length: int = WINDOW) -> torch.Tensor:
    """The ``length`` poses after ``poses[:, anchor]``, in the anchor's frame: (B, T, 3), (B,) -> (B, length, 3)."""
    b = poses.shape[0]
    idx = anchors[:, None] + 1 + torch.arange(length, device=poses.device)[None]  # (B, L)
    after = poses.gather(1, idx[..., None].expand(b, length, 3))  # (B, L, 3)
    origin = poses.gather(1, anchors[:, None, None].expand(b, 1, 3))  # (B, 1, 3)
    c, s = torch.cos(origin[..., 2]), torch.sin(origin[..., 2])
    dx, dy = after[..., 0] - origin[..., 0], after[..., 1] - origin[..., 1]
    dh = torch.atan2(torch.sin(after[..., 2] - origin[..., 2]), torch.cos(after[..., 2] - origin[..., 2]))
    return torch.stack([c * dx + s * dy, -s * dx + c * dy, dh], dim=-1)


class _AdaLNBlock(nn.Module):
    """Transformer block whose norms are modulated by the condition, zero-initialised (starts as identity)."""

    def __init__(self, hidden: int, heads: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(hidden, elementwise_affine=False)
        self.attn = nn.MultiheadAttention(hidden, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(hidden, elementwise_affine=False)
        self.mlp = nn.Sequential(nn.Linear(hidden, 4 * hidden), nn.GELU(), nn.Linear(4 * hidden, hidden))
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(hidden, 6 * hidden))
        nn.init.zeros_(self.modulation[1].weight)
        nn.init.zeros_(self.modulation[1].bias)

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        shift1, scale1, gate1, shift2, scale2, gate2 = self.modulation(c)[:, None].chunk(6, dim=-1)
        h = self.norm1(x) * (1 + scale1) + shift1
        x = x + gate1 * self.attn(h, h, h, need_weights=False)[0]
        h = self.norm2(x) * (1 + scale2) + shift2
        return x + gate2 * self.mlp(h)


class JEPAPredictor(nn.Module):
    """z_sem of the earlier window (B, K, C) and the offset Delta (B,) in frames -> predicted later z_sem."""

    def __init__(
        self,
        channels: int,
        tokens: int,
        hidden: int = 128,
        depth: int = 2,
        heads: int = 4,
        max_offset: int = NUM_ANCHORS - 1,
    ):
        super().__init__()
        self.inp = nn.Linear(channels, hidden)
        self.pos = nn.Parameter(torch.zeros(1, tokens, hidden))
        self.offset = nn.Embedding(max_offset + 1, hidden)
        self.blocks = nn.ModuleList(_AdaLNBlock(hidden, heads) for _ in range(depth))
        self.out = nn.Sequential(nn.LayerNorm(hidden), nn.Linear(hidden, channels))
        nn.init.trunc_normal_(self.pos, std=0.02)

    def no_weight_decay(self) -> set[str]:
        return {"pos"}

    def forward(self, z_sem: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
        c = self.offset(offset)  # (B, H)
        x = self.inp(z_sem) + self.pos  # (B, K, H)
        for block in self.blocks:
            x = block(x, c)
        return self.out(x)  # (B, K, C)


# -------------------------------------------------------------------------------------------- SIGReg


def epps_pulley_knots(n_knots: int = 17, t_max: float = 3.0, device=None, dtype=torch.float32):
    """Knots t_j on [0, t_max] and weights: trapezoid on the half line, doubled, times e^{-t^2/2}."""
    if n_knots < 3 or n_knots % 2 == 0:
        raise ValueError("n_knots must be odd and >= 3")
    t = torch.linspace(0.0, t_max, n_knots, device=device, dtype=dtype)
    delta = t_max / (n_knots - 1)
    w = torch.full((n_knots,), 2.0 * delta, device=device, dtype=dtype)
    w[0] = w[-1] = delta
    return t, w * torch.exp(-0.5 * t**2)


def epps_pulley_from_moments(
    cos_mean: torch.Tensor, sin_mean: torch.Tensor, n: float, t: torch.Tensor, w: torch.Tensor
) -> torch.Tensor:
    """N * sum_j w_j |phi_hat(t_j) - e^{-t_j^2/2}|^2 per slice, from the ECF means (n_knots, S) -> (S,)."""
    err = (cos_mean - torch.exp(-0.5 * t**2)[:, None]) ** 2 + sin_mean**2
    return n * (w[:, None] * err).sum(dim=0)


def sigreg(z: torch.Tensor, directions: torch.Tensor, n_knots: int = 17, t_max: float = 3.0) -> torch.Tensor:
    """SIGReg of samples z (N, D) along unit ``directions`` (D, S): the mean over slices of the
    Epps-Pulley statistic of each projection against N(0, 1), times N (one process)."""
    t, w = epps_pulley_knots(n_knots, t_max, z.device, z.dtype)
    x = z @ directions  # (N, S)
    tx = t[:, None, None] * x[None]  # (n_knots, N, S)
    return epps_pulley_from_moments(torch.cos(tx).mean(1), torch.sin(tx).mean(1), z.shape[0], t, w).mean()


def sigreg_global(z: torch.Tensor, directions: torch.Tensor, n_knots: int = 17, t_max: float = 3.0) -> torch.Tensor:
    """SIGReg over the global batch: the ECF means are summed over ranks with gradients, and the
    statistic is taken with the global N, so the value and gradients do not depend on the split."""
    size, _ = world()
    t, w = epps_pulley_knots(n_knots, t_max, z.device, z.dtype)
    tx = t[:, None, None] * (z @ directions)[None]  # (n_knots, b, S)
    n_local = torch.tensor(float(z.shape[0]), device=z.device, dtype=z.dtype)
    cos_sum = all_reduce_sum_grad(torch.cos(tx).sum(1))
    sin_sum = all_reduce_sum_grad(torch.sin(tx).sum(1))
    n = all_reduce_sum_grad(n_local.detach()) if size > 1 else n_local
    return epps_pulley_from_moments(cos_sum / n, sin_sum / n, n, t, w).mean()


def random_directions(dim: int, slices: int, generator: torch.Generator, device=None) -> torch.Tensor:
    """(dim, slices) unit columns, from a generator every rank seeds alike."""
    a = torch.randn(dim, slices, generator=generator)
    return (a / a.norm(dim=0, keepdim=True)).to(device)


def gaussian_expectation(n_knots: int = 17, t_max: float = 3.0) -> float:
    """E[SIGReg] for standard Gaussian samples: sum_j w_j (1 - e^{-t_j^2}) (independent of N)."""
    t, w = epps_pulley_knots(n_knots, t_max, dtype=torch.float64)
    return float((w * (1 - torch.exp(-(t**2)))).sum())


__all__ = [
    "JEPAPredictor",
    "gaussian_expectation",
    "random_directions",
    "scene_poses",
    "sigreg",
    "sigreg_global",
    "windows",
]


# ------------------------------------------------------------------------------------ the loss term


@dataclass(frozen=True)
class PredictorConfig:
    hidden: int = 128
    depth: int = 2
    heads: int = 4

    def __post_init__(self) -> None:
        for name in ("hidden", "depth", "heads"):
            if getattr(self, name) < 1:
                raise ValueError(f"predictor.{name}={getattr(self, name)}: must be >= 1")
        if self.hidden % self.heads:
            raise ValueError(f"predictor.hidden={self.hidden} is not divisible by its {self.heads} heads")


@dataclass(frozen=True)
class JEPATrajConfig:
    """JEPA-Traj's settings (``tokenizer.terms.jepa``)."""

    lambda_pred: float = 1.0  # (LeWM)
    lambda_sigreg: float = 5.0e-4  # (paper)
    sigreg_reference_batch: int = 128  # the batch size lambda_sigreg refers to (LeWM's)
    slices: int = 1024  # (LeWM)
    knots: int = 17  # (LeWM)
    t_max: float = 3.0  # (LeWM)
    predictor: PredictorConfig = field(default_factory=PredictorConfig)

    def __post_init__(self) -> None:
        if isinstance(self.predictor, dict):
            object.__setattr__(self, "predictor", PredictorConfig(**self.predictor))
        for name in ("lambda_pred", "lambda_sigreg"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}={getattr(self, name)}: must be >= 0")
        for name in ("sigreg_reference_batch", "slices"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)}: must be >= 1")
        if self.knots < 3 or self.knots % 2 == 0:
            raise ValueError(f"knots={self.knots}: Simpson's rule needs an odd number of knots, at least 3")
        if not self.t_max > 0:
            raise ValueError(f"t_max={self.t_max}: must be > 0")


class JEPATrajTerm(LossTerm):
    """``lambda_pred * L_pred + lambda_sigreg' * SIGReg`` (the jepa objective): the earlier window's z_sem
    predicts the later window's; SIGReg per token position on the global batch. ``lambda_sigreg'`` keeps
    ``lambda * N`` at its value for ``sigreg_reference_batch`` (SIGReg's statistic grows with N)."""

    config_class = JEPATrajConfig
    needs = ("history", "future")
    frames = (4, 10)  # 14 poses at -1.5 ... 5.0 s: anchors at -1.5 ... +1.0 s
    frames_reason = "JEPA-Traj needs 4 history and 10 future frames (its windows span -1.5 ... 5 s)"

    def __init__(self, context: TermContext, **settings):
        super().__init__()
        self.cfg = cfg = JEPATrajConfig(**settings)
        tok = context.tokenizer
        self.predictor = JEPAPredictor(tok.sem_channels, tok.num_tokens, **vars(cfg.predictor))
        self.seed = int(context.seed)
        self.offset_random = KeyedRandom(context.seed, "jepa_offset")
        self.anchor_random = KeyedRandom(context.seed, "jepa_anchor")
        self.sigreg_weight = cfg.lambda_sigreg * cfg.sigreg_reference_batch / context.global_batch

    def windows(self, batch: dict, epoch: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Earlier and later windows (B, 8, 3) and their offset Delta (B,) in frames, keyed per sample."""
        idx = batch["scene_idx"]
        u_offset = self.offset_random.uniform(epoch, idx, dtype=torch.float64)
        offset = 1 + (u_offset * (NUM_ANCHORS - 1)).long().clamp_max(NUM_ANCHORS - 2)  # 1 ... 5
        u_anchor = self.anchor_random.uniform(epoch, idx, dtype=torch.float64)
        first = (u_anchor * (NUM_ANCHORS - offset)).long()  # 0 ... 5 - Delta
        poses = scene_poses(batch["history"], batch["future"])
        return windows(poses, first), windows(poses, first + offset), offset

    def forward(self, tokenizer, batch: dict, out: dict, epoch: int, step: int) -> TermResult:
        early, late, offset = self.windows(batch, epoch)
        z1, _ = tokenizer.encode(early)
        z2, _ = tokenizer.encode(late)
        pred = F.mse_loss(self.predictor(z1, offset), z2)
        gen = keyed_generator(self.seed, "sigreg", step)  # the same directions on every rank
        c = self.cfg
        dirs = random_directions(z1.shape[-1], c.slices, gen, z1.device)
        stat = torch.stack(
            [sigreg_global(z[:, k], dirs, c.knots, c.t_max) for z in (z1, z2) for k in range(z.shape[1])]
        ).mean()
        return TermResult(
            {"jepa_pred": pred, "sigreg": stat}, {"jepa_pred": c.lambda_pred, "sigreg": self.sigreg_weight}
        )
