"""Probes: do the world model's tokens carry context that ego status and command lack?

Small networks are trained on the train split and scored on val to predict the future
displacement at 2 s and 4 s and the behaviour class, from (a) ego status + command alone,
(b) + the frozen world model's tokens, (c) + the tokens of the same encoder at random
initialisation. (b) beating (a) and (c) means the pretrained tokens hold predictive scene context.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from walt.data.behavior import BEHAVIOR_CLASSES, OTHER


@dataclass
class ProbeData:
    ego: np.ndarray  # (N, 8) ego status
    tokens: np.ndarray | None  # (N, M, d) or None
    target: np.ndarray  # (N, 4) x, y at 2 s and 4 s
    behavior: np.ndarray  # (N,) 0..6 (6 = other)


def probe_data(index_arrays: dict, tokens: np.ndarray | None) -> ProbeData:
    traj = index_arrays["trajectory"]
    behavior = index_arrays["behavior"].astype(np.int64)
    behavior = np.where(behavior == OTHER, len(BEHAVIOR_CLASSES), behavior)
    target = np.concatenate([traj[:, 3, :2], traj[:, 7, :2]], axis=1).astype(np.float32)
    return ProbeData(index_arrays["ego_status"].astype(np.float32), tokens, target, behavior)


class Probe(nn.Module):
    def __init__(self, token_shape: tuple[int, int] | None, hidden: int = 256, per_token: int = 16):
        super().__init__()
        self.reduce = nn.Linear(token_shape[1], per_token) if token_shape else None
        width = 8 + (token_shape[0] * per_token if token_shape else 0)
        self.mlp = nn.Sequential(
            nn.Linear(width, hidden),
            nn.GELU(),
            nn.Linear(hidden, hidden),
            nn.GELU(),
            nn.Linear(hidden, 4 + len(BEHAVIOR_CLASSES) + 1),
        )

    def forward(self, ego: torch.Tensor, tokens: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        x = ego
        if self.reduce is not None:
            x = torch.cat([ego, self.reduce(tokens).flatten(1)], dim=1)
        out = self.mlp(x)
        return out[:, :4], out[:, 4:]


def train_probe(
    train: ProbeData, val: ProbeData, epochs: int = 30, batch: int = 256, lr: float = 1e-3, seed: int = 0
) -> dict[str, float]:
    """Fit on ``train``, report on ``val``: L2 at 2 s and 4 s (m) and behaviour accuracy."""
    torch.manual_seed(seed)
    shape = tuple(train.tokens.shape[1:]) if train.tokens is not None else None
    model = Probe(shape)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    mean, std = train.ego.mean(0), train.ego.std(0) + 1e-6

    def tensors(d: ProbeData):
        ego = torch.from_numpy((d.ego - mean) / std)
        tok = torch.from_numpy(d.tokens.astype(np.float32)) if d.tokens is not None else None
        return ego, tok, torch.from_numpy(d.target), torch.from_numpy(d.behavior)

    ego, tok, target, cls = tensors(train)
    g = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        for idx in torch.randperm(len(ego), generator=g).split(batch):
            reg, logits = model(ego[idx], tok[idx] if tok is not None else None)
            loss = nn.functional.smooth_l1_loss(reg, target[idx]) + nn.functional.cross_entropy(logits, cls[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    model.eval()
    ego, tok, target, cls = tensors(val)
    with torch.no_grad():
        reg, logits = model(ego, tok)
    err = (reg - target).reshape(-1, 2, 2).norm(dim=-1)  # (N, 2): at 2 s and 4 s
    return {
        "l2_2s": float(err[:, 0].mean()),
        "l2_4s": float(err[:, 1].mean()),
        "behavior_accuracy": float((logits.argmax(1) == cls).float().mean()),
    }
