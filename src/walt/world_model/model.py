"""The embedded world model: a BEV-history encoder to an h x w token grid, and a future-BEV decoder.

The encoder is what WALT uses, frozen: strided convolutions down to the token grid, a learned 2-D
positional embedding per grid cell, and a small transformer over the tokens. The decoder only
serves pretraining: it predicts the dynamic layers of the next 2 s (other vehicles, ego, red
lights at +0.5 ... +2.0 s) from the tokens, so the tokens must carry where things are going.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn

from walt.utils.fields import count


@dataclass(frozen=True)
class WorldModelConfig:
    in_channels: int = 15  # len(walt.world_model.bev.CHANNELS); the stage derives it
    out_channels: int = 12  # 3 dynamic layers x 4 future frames; derived
    raster: int = 64  # input size in pixels (square): world_model.grid.size; derived
    grid: int = count(8)  # tokens per side: M = grid^2
    width: int = count(16)  # channels of the first convolution (doubling per stride)
    d_model: int = count(128)  # d_w, the token width
    layers: int = count(2)
    heads: int = count(4)

    def __post_init__(self) -> None:
        ratio = self.raster // self.grid
        if self.raster % self.grid or ratio & (ratio - 1) or ratio < 2:
            raise ValueError(f"raster {self.raster} must be grid {self.grid} times a power of two >= 2")
        if self.d_model % self.heads:
            raise ValueError(f"d_model {self.d_model} is not divisible by {self.heads} heads")
        for c in (self.width * 2**k for k in range(self.downsamples)):  # GroupNorm(min(8, c), c) per stride
            if c % min(8, c):
                raise ValueError(f"width {self.width}: its stride's {c} channels do not split into 8 groups")

    @property
    def tokens(self) -> int:
        return self.grid * self.grid

    @property
    def downsamples(self) -> int:
        return int(math.log2(self.raster // self.grid))


def _block(c_in: int, c_out: int, stride: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1),
        nn.GroupNorm(min(8, c_out), c_out),
        nn.GELU(),
        nn.Conv2d(c_out, c_out, 3, padding=1),
        nn.GroupNorm(min(8, c_out), c_out),
        nn.GELU(),
    )


class BevEncoder(nn.Module):
    """(B, C, H, W) BEV history -> (B, grid*grid, d_model) tokens; token i is grid cell (i // grid, i % grid)."""

    def __init__(self, cfg: WorldModelConfig):
        super().__init__()
        self.cfg = cfg
        chans = [cfg.width * 2**k for k in range(cfg.downsamples)]
        convs, c = [], cfg.in_channels
        for c_out in chans:
            convs.append(_block(c, c_out, 2))
            c = c_out
        self.convs = nn.Sequential(*convs)
        self.proj = nn.Conv2d(c, cfg.d_model, 1)
        self.pos = nn.Parameter(torch.zeros(1, cfg.tokens, cfg.d_model))
        nn.init.trunc_normal_(self.pos, std=0.02)
        layer = nn.TransformerEncoderLayer(
            cfg.d_model, cfg.heads, 2 * cfg.d_model, dropout=0.0, activation="gelu", batch_first=True, norm_first=True
        )
        self.transformer = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(cfg.d_model)

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        x = self.proj(self.convs(bev))  # (B, D, g, g)
        x = x.flatten(2).transpose(1, 2) + self.pos  # (B, M, D)
        return self.norm(self.transformer(x))  # (B, M, D)


class BevDecoder(nn.Module):
    """(B, M, D) tokens -> (B, out_channels, H, W) logits of the future dynamic layers."""

    def __init__(self, cfg: WorldModelConfig):
        super().__init__()
        self.cfg = cfg
        chans = [cfg.width * 2**k for k in reversed(range(cfg.downsamples))]
        ups, c = [], cfg.d_model
        for c_out in chans:
            ups += [nn.ConvTranspose2d(c, c_out, 4, stride=2, padding=1), nn.GroupNorm(min(8, c_out), c_out), nn.GELU()]
            c = c_out
        self.ups = nn.Sequential(*ups)
        self.head = nn.Conv2d(c, cfg.out_channels, 3, padding=1)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        b, m, d = tokens.shape
        g = self.cfg.grid
        x = tokens.transpose(1, 2).reshape(b, d, g, g)  # (B, D, g, g)
        return self.head(self.ups(x))  # (B, out, H, W)


class BevWorldModel(nn.Module):
    """``BevWorldModel(cfg)`` or ``BevWorldModel(**fields of WorldModelConfig)`` (a Hydra ``_target_``)."""

    config_class = WorldModelConfig

    def __init__(self, cfg: WorldModelConfig | None = None, **fields):
        super().__init__()
        self.cfg = cfg = cfg if cfg is not None else WorldModelConfig(**fields)
        self.encoder = BevEncoder(cfg)
        self.decoder = BevDecoder(cfg)

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.encoder(bev))

    def config_dict(self) -> dict:
        return asdict(self.cfg)


def save_encoder(path, encoder: BevEncoder) -> None:
    """Write the frozen encoder (config and weights) atomically; read back with :func:`load_encoder`."""
    import io

    from walt.utils.io import atomic_write_bytes

    buf = io.BytesIO()
    torch.save({"config": asdict(encoder.cfg), "state_dict": encoder.state_dict()}, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_encoder(path, device: str | torch.device = "cpu") -> BevEncoder:
    """The frozen encoder: eval mode, no gradients (``torch.load(weights_only=True)``)."""
    blob = torch.load(path, map_location=device, weights_only=True)
    encoder = BevEncoder(WorldModelConfig(**blob["config"]))
    encoder.load_state_dict(blob["state_dict"])
    encoder.eval().requires_grad_(False)
    return encoder.to(device)
