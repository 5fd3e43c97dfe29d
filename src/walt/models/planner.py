"""The flow planner: an Epona-TrajDiT-style transformer that predicts the velocity of trajectory tokens.

Epona's TrajDiT (Zhang et al., "Epona: Autoregressive Diffusion World Model for Autonomous Driving",
ICCV 2025) is a small Flux/MM-DiT: trajectory tokens and condition tokens pass through dual-stream
blocks (separate weights per stream, one joint attention), then single-stream blocks over the
concatenated sequence; every block is modulated (adaLN) by an embedding of the flow time t only;
queries and keys are RMS-normalised per head; trajectory tokens carry rotary positions, condition
tokens none. What this module adds for WALT:

- trajectory tokens are either raw waypoints (8 tokens x 3) or a tokenizer's latents (K x 32): the
  network only sees ``(num_tokens, in_channels)``;
- condition tokens are the frozen world model's tokens projected to the hidden size **plus a learned
  2-D positional embedding of their grid cell** (Epona's tokens carry position from its backbone;
  a generic store's may not), switchable off, optionally average-pooled on the grid first
  (``cond_pool``), and an ego-status token (velocity, acceleration, driving command).

``forward`` can also return the trajectory stream after the last dual-stream block, which REPA-Traj
aligns. Shapes: B batch, L trajectory tokens, M condition tokens, H hidden.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from walt.utils.fields import count


@dataclass(frozen=True)
class PlannerConfig:
    num_tokens: int  # L: 8 raw waypoints or K latent tokens
    in_channels: int  # 3 (x, y, yaw) or the tokenizer's channels (32)
    cond_channels: int  # d_w of the world model's tokens
    cond_grid: tuple[int, int] | None = None  # (h, w) of the condition tokens, row-major
    hidden: int = count(128)
    heads: int = count(4)
    dual_blocks: int = count(2, least=0)
    single_blocks: int = count(2, least=0)
    mlp_ratio: float = 4.0
    qkv_bias: bool = True
    cond_pos: bool = True  # learned 2-D positional embedding of the condition's grid cells
    cond_pool: tuple[int, int] | None = (4, 4)  # average-pool the condition grid to (h, w) first (None: not)
    ego_channels: int = count(8, least=0)  # 0: no ego-status token
    rope_theta: float = 10000.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "cond_grid", _pair(self.cond_grid))
        object.__setattr__(self, "cond_pool", _pair(self.cond_pool))
        if self.hidden % self.heads or (self.hidden // self.heads) % 2:
            raise ValueError(f"hidden {self.hidden} must split into {self.heads} heads of even size")
        if not self.mlp_ratio > 0 or not self.rope_theta > 0:
            raise ValueError(f"mlp_ratio {self.mlp_ratio} and rope_theta {self.rope_theta} must be > 0")
        if (self.cond_pos or self.cond_pool) and self.cond_grid is None:
            raise ValueError(
                "the condition tokens have no grid (the token store records none): "
                "set planner.model.cond_pos=false and planner.model.cond_pool=null"
            )
        if self.cond_pool is not None:
            (h, w), (ph, pw) = self.cond_grid, self.cond_pool
            if h % ph or w % pw:
                raise ValueError(f"cannot average-pool a {h}x{w} condition grid to {ph}x{pw}")

    @property
    def grid(self) -> tuple[int, int] | None:
        """The grid the condition tokens have inside the planner (after pooling)."""
        return self.cond_pool or self.cond_grid

    @property
    def num_cond_tokens(self) -> int | None:
        """Condition tokens the blocks see: the (pooled) grid plus the ego token (``None`` without a
        grid: then it is however many tokens the store holds per scene)."""
        if self.grid is None:
            return None
        return self.grid[0] * self.grid[1] + (self.ego_channels > 0)


def _pair(v) -> tuple[int, int] | None:
    return None if v is None else (int(v[0]), int(v[1]))


# ------------------------------------------------------------------------------------- embeddings


def timestep_embedding(t: torch.Tensor, dim: int = 256, max_period: float = 10000.0) -> torch.Tensor:
    """Sinusoid of 1000 t (Epona/Flux): (B,) in [0, 1] -> (B, dim), cosines then sines."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = 1000.0 * t.float()[:, None] * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


class TimestepEmbedder(nn.Module):
    def __init__(self, hidden: int, freq_dim: int = 256):
        super().__init__()
        self.freq_dim = freq_dim
        self.mlp = nn.Sequential(nn.Linear(freq_dim, hidden), nn.SiLU(), nn.Linear(hidden, hidden))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        return self.mlp(timestep_embedding(t, self.freq_dim))  # (B, H)


class ConditionEncoder(nn.Module):
    """World-model tokens (B, M, d_w) [+ ego status (B, E)] -> condition tokens (B, M' [+ 1], H)."""

    def __init__(self, cfg: PlannerConfig):
        super().__init__()
        self.cfg = cfg
        self.proj = nn.Linear(cfg.cond_channels, cfg.hidden)
        if cfg.cond_pos:
            h, w = cfg.grid
            self.row = nn.Parameter(torch.zeros(h, cfg.hidden))
            self.col = nn.Parameter(torch.zeros(w, cfg.hidden))
            nn.init.trunc_normal_(self.row, std=0.02)
            nn.init.trunc_normal_(self.col, std=0.02)
        self.ego = nn.Linear(cfg.ego_channels, cfg.hidden) if cfg.ego_channels else None

    def no_weight_decay(self) -> set[str]:
        return {"row", "col"} if self.cfg.cond_pos else set()

    def pool(self, tokens: torch.Tensor) -> torch.Tensor:
        if self.cfg.cond_pool is None:
            return tokens
        b, m, d = tokens.shape
        h, w = self.cfg.cond_grid
        if m != h * w:
            raise ValueError(f"expected {h}x{w} = {h * w} condition tokens, got {m}")
        grid = tokens.transpose(1, 2).reshape(b, d, h, w)
        return F.adaptive_avg_pool2d(grid, self.cfg.cond_pool).flatten(2).transpose(1, 2)  # (B, M', d)

    def forward(self, tokens: torch.Tensor, ego: torch.Tensor | None = None) -> torch.Tensor:
        x = self.proj(self.pool(tokens.to(self.proj.weight.dtype)))  # (B, M', H)
        if self.cfg.cond_pos:
            pos = (self.row[:, None] + self.col[None]).flatten(0, 1)  # (h w, H), row-major like the tokens
            if x.shape[1] != pos.shape[0]:
                raise ValueError(f"expected {pos.shape[0]} condition tokens ({self.cfg.grid} grid), got {x.shape[1]}")
            x = x + pos
        if self.ego is not None:
            if ego is None:
                raise ValueError("this planner has an ego-status token: pass ego_status")
            x = torch.cat([x, self.ego(ego.to(x.dtype))[:, None]], dim=1)  # (B, M' + 1, H)
        return x


# ------------------------------------------------------------------------------------- attention


def rope(x: torch.Tensor, positions: torch.Tensor, theta: float) -> torch.Tensor:
    """Rotary embedding of (B, heads, S, d) by integer positions (S,); position 0 is the identity."""
    d = x.shape[-1]
    freqs = theta ** (-torch.arange(0, d, 2, device=x.device, dtype=torch.float32) / d)  # (d/2,)
    angles = positions.float()[:, None] * freqs[None]  # (S, d/2)
    cos, sin = angles.cos().to(x.dtype), angles.sin().to(x.dtype)
    x1, x2 = x[..., 0::2], x[..., 1::2]
    return torch.stack([x1 * cos - x2 * sin, x1 * sin + x2 * cos], dim=-1).flatten(-2)


class QKNorm(nn.Module):
    def __init__(self, head_dim: int):
        super().__init__()
        self.q = nn.RMSNorm(head_dim, eps=1e-6)
        self.k = nn.RMSNorm(head_dim, eps=1e-6)

    def forward(self, q: torch.Tensor, k: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.q(q), self.k(k)


def attention(q, k, v, positions: torch.Tensor, theta: float) -> torch.Tensor:
    """Joint attention over the whole sequence: (B, heads, S, d) each -> (B, S, heads d)."""
    q, k = rope(q, positions, theta), rope(k, positions, theta)
    out = F.scaled_dot_product_attention(q, k, v)  # (B, heads, S, d)
    return out.transpose(1, 2).flatten(2)


def _split_heads(qkv: torch.Tensor, heads: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    b, s, _ = qkv.shape
    q, k, v = qkv.reshape(b, s, 3, heads, -1).permute(2, 0, 3, 1, 4)  # 3 x (B, heads, S, d)
    return q, k, v


class Modulation(nn.Module):
    """adaLN parameters from the time embedding: (B, H) -> n tensors (B, 1, H)."""

    def __init__(self, hidden: int, n: int):
        super().__init__()
        self.n = n
        self.lin = nn.Linear(hidden, n * hidden)

    def forward(self, vec: torch.Tensor) -> list[torch.Tensor]:
        return list(self.lin(F.silu(vec))[:, None].chunk(self.n, dim=-1))


def _modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return F.layer_norm(x, x.shape[-1:], eps=1e-6) * (1 + scale) + shift


class _Stream(nn.Module):
    """One stream's weights in a dual-stream block."""

    def __init__(self, cfg: PlannerConfig):
        super().__init__()
        h = cfg.hidden
        self.mod = Modulation(h, 6)
        self.qkv = nn.Linear(h, 3 * h, bias=cfg.qkv_bias)
        self.norm = QKNorm(h // cfg.heads)
        self.proj = nn.Linear(h, h)
        self.mlp = nn.Sequential(
            nn.Linear(h, int(h * cfg.mlp_ratio)), nn.GELU(approximate="tanh"), nn.Linear(int(h * cfg.mlp_ratio), h)
        )


class DualStreamBlock(nn.Module):
    """Separate weights for the condition and the trajectory stream, one attention over both."""

    def __init__(self, cfg: PlannerConfig):
        super().__init__()
        self.heads, self.theta = cfg.heads, cfg.rope_theta
        self.cond = _Stream(cfg)
        self.traj = _Stream(cfg)

    def forward(self, c: torch.Tensor, x: torch.Tensor, vec: torch.Tensor, positions: torch.Tensor):
        qkvs, mods = [], []
        for stream, h in ((self.cond, c), (self.traj, x)):
            m = stream.mod(vec)  # shift1, scale1, gate1, shift2, scale2, gate2
            q, k, v = _split_heads(stream.qkv(_modulate(h, m[0], m[1])), self.heads)
            q, k = stream.norm(q, k)
            qkvs.append((q, k, v))
            mods.append(m)
        q, k, v = (torch.cat(parts, dim=2) for parts in zip(*qkvs, strict=True))  # [cond; traj]
        out = attention(q, k, v, positions, self.theta)  # (B, M + L, H)
        out_c, out_x = out[:, : c.shape[1]], out[:, c.shape[1] :]
        new = []
        for stream, h, a, m in ((self.cond, c, out_c, mods[0]), (self.traj, x, out_x, mods[1])):
            h = h + m[2] * stream.proj(a)
            new.append(h + m[5] * stream.mlp(_modulate(h, m[3], m[4])))
        return new[0], new[1]


class SingleStreamBlock(nn.Module):
    """Shared weights over the concatenated sequence; attention and MLP in parallel (Flux)."""

    def __init__(self, cfg: PlannerConfig):
        super().__init__()
        h = cfg.hidden
        self.heads, self.theta, self.mlp_hidden = cfg.heads, cfg.rope_theta, int(h * cfg.mlp_ratio)
        self.mod = Modulation(h, 3)
        self.linear1 = nn.Linear(h, 3 * h + self.mlp_hidden)
        self.norm = QKNorm(h // cfg.heads)
        self.linear2 = nn.Linear(h + self.mlp_hidden, h)

    def forward(self, s: torch.Tensor, vec: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        shift, scale, gate = self.mod(vec)
        qkv, mlp = self.linear1(_modulate(s, shift, scale)).split([3 * s.shape[-1], self.mlp_hidden], dim=-1)
        q, k, v = _split_heads(qkv, self.heads)
        q, k = self.norm(q, k)
        out = attention(q, k, v, positions, self.theta)
        return s + gate * self.linear2(torch.cat([out, F.gelu(mlp, approximate="tanh")], dim=-1))


class FinalLayer(nn.Module):
    def __init__(self, hidden: int, out_channels: int):
        super().__init__()
        self.mod = Modulation(hidden, 2)
        self.linear = nn.Linear(hidden, out_channels)

    def forward(self, x: torch.Tensor, vec: torch.Tensor) -> torch.Tensor:
        shift, scale = self.mod(vec)
        return self.linear(_modulate(x, shift, scale))


# ------------------------------------------------------------------------------------- the planner


class TrajDiT(nn.Module):
    """Velocity of the trajectory tokens z_t (B, L, C) at flow time t, given the condition.

    ``TrajDiT(cfg)`` or ``TrajDiT(**fields of PlannerConfig)`` (a Hydra ``_target_``)."""

    config_class = PlannerConfig

    def __init__(self, cfg: PlannerConfig | None = None, **fields):
        super().__init__()
        self.cfg = cfg = cfg if cfg is not None else PlannerConfig(**fields)
        self.traj_in = nn.Linear(cfg.in_channels, cfg.hidden)
        self.time_in = TimestepEmbedder(cfg.hidden)
        self.cond_in = ConditionEncoder(cfg)
        self.dual = nn.ModuleList(DualStreamBlock(cfg) for _ in range(cfg.dual_blocks))
        self.single = nn.ModuleList(SingleStreamBlock(cfg) for _ in range(cfg.single_blocks))
        self.final = FinalLayer(cfg.hidden, cfg.in_channels)

    def encode_condition(self, wm_tokens: torch.Tensor, ego_status: torch.Tensor | None = None) -> torch.Tensor:
        """The condition stream's input (B, M', H); it does not depend on t, so a sampler computes it once."""
        return self.cond_in(wm_tokens, ego_status)

    def forward(
        self,
        z_t: torch.Tensor,
        t: torch.Tensor,
        wm_tokens: torch.Tensor | None = None,
        ego_status: torch.Tensor | None = None,
        cond: torch.Tensor | None = None,
        return_hidden: bool = False,
    ):
        """z_t (B, L, C), t (B,), wm_tokens (B, M, d_w), ego_status (B, E) -> velocity (B, L, C).

        ``cond`` (from :meth:`encode_condition`) replaces ``wm_tokens``/``ego_status``. With
        ``return_hidden`` also returns the trajectory stream after the last dual-stream block (B, L, H).
        """
        if cond is None:
            cond = self.encode_condition(wm_tokens, ego_status)
        x = self.traj_in(z_t)  # (B, L, H)
        vec = self.time_in(t)  # (B, H)
        m, n = cond.shape[1], x.shape[1]
        positions = torch.cat([torch.zeros(m, device=x.device), torch.arange(n, device=x.device)])  # cond: none
        c = cond
        for block in self.dual:
            c, x = block(c, x, vec, positions)
        hidden = x
        s = torch.cat([c, x], dim=1)  # (B, M + L, H)
        for block in self.single:
            s = block(s, vec, positions)
        v = self.final(s[:, m:], vec)  # (B, L, C)
        return (v, hidden) if return_hidden else v

    def config_dict(self) -> dict:
        return asdict(self.cfg)
