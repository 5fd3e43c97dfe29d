"""The dual-branch trajectory tokenizer of WALT: P waypoints -> K tokens of semantic + reconstruction channels.

A shared encoder embeds each waypoint (x, y, yaw), mixes them with a small transformer, and merges
each group of q = P / K consecutive waypoints into one token. Two refiners split every token into
``z_sem`` (semantic, the part WALT aligns with the world model or JEPA-Traj trains) and ``z_rec``
(reconstruction); ``z_A = [z_sem; z_rec]``. The decoder maps ``z_A`` back to the waypoints. During
training the whole ``z_sem`` of a sample is zeroed before decoding with probability ``p_sem``, so
``z_rec`` must keep the geometry (the paper's semantic masking); the caller draws that mask.
Trajectories are normalised per waypoint and channel with statistics from the train split, kept
as buffers, so checkpoints carry them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from walt.utils.fields import count


@dataclass(frozen=True)
class TokenizerConfig:
    num_poses: int = count(8)  # P
    num_tokens: int = count(2)  # K (q = P / K waypoints per token)
    sem_channels: int = count(24)
    rec_channels: int = count(8)
    hidden: int = count(128)
    depth: int = count(2)  # transformer layers in the encoder and in the decoder
    heads: int = count(4)
    p_sem: float = 0.5  # probability of masking the whole z_sem of a sample in training

    def __post_init__(self) -> None:
        if self.num_poses % self.num_tokens:
            raise ValueError(f"{self.num_poses} waypoints do not split into {self.num_tokens} tokens")
        if self.hidden % self.heads:
            raise ValueError(f"hidden {self.hidden} is not divisible by {self.heads} heads")
        if not 0.0 <= self.p_sem <= 1.0:
            raise ValueError("p_sem must be in [0, 1]")

    @property
    def channels(self) -> int:
        return self.sem_channels + self.rec_channels

    @property
    def q(self) -> int:
        return self.num_poses // self.num_tokens


def _transformer(hidden: int, heads: int, depth: int) -> nn.TransformerEncoder:
    layer = nn.TransformerEncoderLayer(
        hidden, heads, 4 * hidden, dropout=0.0, activation="gelu", batch_first=True, norm_first=True
    )
    return nn.TransformerEncoder(layer, depth, enable_nested_tensor=False)


def _mlp(c_in: int, hidden: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.LayerNorm(c_in), nn.Linear(c_in, hidden), nn.GELU(), nn.Linear(hidden, c_out))


class TrajectoryTokenizer(nn.Module):
    """``TrajectoryTokenizer(cfg)`` or ``TrajectoryTokenizer(**fields of TokenizerConfig)`` (a Hydra ``_target_``).

    Another tokenizer network is any module with this interface (``encode``, ``decode``, ``forward``,
    ``normalize``/``denormalize``/``set_normalization``, ``config_dict``, a ``cfg`` with ``num_tokens``,
    ``sem_channels`` and ``channels``) and a ``config_class`` whose fields its YAML section sets."""

    config_class = TokenizerConfig

    def __init__(self, cfg: TokenizerConfig | None = None, **fields):
        super().__init__()
        self.cfg = cfg = cfg if cfg is not None else TokenizerConfig(**fields)
        p, h = cfg.num_poses, cfg.hidden
        self.register_buffer("mean", torch.zeros(p, 3))
        self.register_buffer("std", torch.ones(p, 3))
        self.embed = nn.Linear(3, h)
        self.pos = nn.Parameter(torch.zeros(1, p, h))
        self.encoder = _transformer(h, cfg.heads, cfg.depth)
        self.merge = nn.Linear(cfg.q * h, h)  # q consecutive waypoints -> one token
        self.sem_refiner = _mlp(h, h, cfg.sem_channels)
        self.rec_refiner = _mlp(h, h, cfg.rec_channels)
        self.expand = nn.Linear(cfg.channels, cfg.q * h)  # one token -> its q waypoints
        self.dec_pos = nn.Parameter(torch.zeros(1, p, h))
        self.decoder = _transformer(h, cfg.heads, cfg.depth)
        self.head = nn.Sequential(nn.LayerNorm(h), nn.Linear(h, 3))
        nn.init.trunc_normal_(self.pos, std=0.02)
        nn.init.trunc_normal_(self.dec_pos, std=0.02)

    def no_weight_decay(self) -> set[str]:
        return {"pos", "dec_pos"}

    # ------------------------------------------------------------------ normalisation

    @torch.no_grad()
    def set_normalization(self, trajectories: torch.Tensor) -> None:
        """Per-waypoint, per-channel mean and std of (N, P, 3) train trajectories."""
        self.mean.copy_(trajectories.mean(0))
        self.std.copy_(trajectories.std(0).clamp_min(1e-3))

    def normalize(self, traj: torch.Tensor) -> torch.Tensor:
        return (traj - self.mean) / self.std

    def denormalize(self, traj_n: torch.Tensor) -> torch.Tensor:
        return traj_n * self.std + self.mean

    # ------------------------------------------------------------------ encode / decode

    def encode(self, traj: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, P, 3) waypoints in metres/radians -> z_sem (B, K, C_sem), z_rec (B, K, C_rec)."""
        b = traj.shape[0]
        x = self.embed(self.normalize(traj)) + self.pos  # (B, P, H)
        x = self.encoder(x)  # (B, P, H)
        x = self.merge(x.reshape(b, self.cfg.num_tokens, -1))  # (B, K, H)
        return self.sem_refiner(x), self.rec_refiner(x)

    def decode(self, z_a: torch.Tensor) -> torch.Tensor:
        """z_A (B, K, C_sem + C_rec) -> (B, P, 3) waypoints in metres/radians."""
        return self.denormalize(self.decode_normalized(z_a))

    def decode_normalized(self, z_a: torch.Tensor) -> torch.Tensor:
        b = z_a.shape[0]
        x = self.expand(z_a).reshape(b, self.cfg.num_poses, -1) + self.dec_pos  # (B, P, H)
        return self.head(self.decoder(x))  # (B, P, 3), normalised

    def forward(self, traj: torch.Tensor, sem_mask: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Encode and decode; ``sem_mask`` (B,) bool zeroes those samples' z_sem before decoding only.

        Returns ``z_sem`` and ``z_rec`` (unmasked), ``z_a`` (unmasked, what Stage 2 generates) and
        ``recon_n`` (B, P, 3), the normalised reconstruction.
        """
        z_sem, z_rec = self.encode(traj)
        z_dec = z_sem if sem_mask is None else z_sem * (~sem_mask).to(z_sem.dtype)[:, None, None]
        recon_n = self.decode_normalized(torch.cat([z_dec, z_rec], dim=-1))
        return {"z_sem": z_sem, "z_rec": z_rec, "z_a": torch.cat([z_sem, z_rec], dim=-1), "recon_n": recon_n}

    def config_dict(self) -> dict:
        return asdict(self.cfg)


def tokenizer_spec(tokenizer: nn.Module) -> dict:
    """What rebuilds ``tokenizer``'s network: its class (``_target_``) and config."""
    cls = type(tokenizer)
    return {"_target_": f"{cls.__module__}.{cls.__qualname__}", **tokenizer.config_dict()}


def build_tokenizer(spec: dict) -> nn.Module:
    """The tokenizer network a spec names (``_target_``; a spec without one is a ``TrajectoryTokenizer``'s)."""
    from hydra.utils import get_class

    fields = dict(spec)
    target = fields.pop("_target_", f"{TrajectoryTokenizer.__module__}.{TrajectoryTokenizer.__qualname__}")
    return get_class(target)(**fields)


def tokenizer_config(spec: dict):
    """The config a tokenizer spec (``_target_`` and fields) builds, by its class's ``config_class``."""
    from hydra.utils import get_class

    fields = dict(spec)
    target = fields.pop("_target_", f"{TrajectoryTokenizer.__module__}.{TrajectoryTokenizer.__qualname__}")
    return get_class(target).config_class(**fields)


def save_tokenizer(path, tokenizer: nn.Module, extra: dict | None = None) -> None:
    """Spec, weights and normalisation (everything Stage 2 needs to encode and decode), atomically."""
    import io

    from walt.utils.io import atomic_write_bytes

    buf = io.BytesIO()
    torch.save({"config": tokenizer_spec(tokenizer), "state_dict": tokenizer.state_dict(), "extra": extra or {}}, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_tokenizer(path, device: str | torch.device = "cpu", frozen: bool = True) -> nn.Module:
    blob = torch.load(path, map_location=device, weights_only=True)
    tok = build_tokenizer(blob["config"])
    tok.load_state_dict(blob["state_dict"])
    if frozen:
        tok.eval().requires_grad_(False)
    return tok.to(device)
