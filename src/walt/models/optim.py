"""The one optimiser and learning-rate schedule every training task uses.

AdamW over two parameter groups: weight decay on matrices, none on vectors and scalars (biases,
norms, the logit scale) nor on the parameters a module names in ``no_weight_decay()`` (positional
embeddings, as timm does). A module may give some of its parameters a learning rate of their own
(``own_learning_rates(total_steps)``: ``{name: lr}``; WALT's logit scale); each gets a group of its
own without weight decay, and the schedule scales it as it scales the others. The schedule is a
linear warm-up and then either a constant rate or a cosine from the peak down to ``floor`` times
the peak at the last step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

SCHEDULES = ("constant", "cosine")


@dataclass(frozen=True)
class OptimConfig:
    lr: float
    weight_decay: float
    betas: tuple[float, float] = (0.9, 0.999)  # torch's AdamW default
    schedule: Literal["constant", "cosine"] = "constant"  # SCHEDULES
    warmup_steps: int = 0
    floor: float = 0.0  # cosine: the last step's rate as a fraction of the peak
    decay_vectors: bool = False  # true: decay every parameter (one group)

    def __post_init__(self) -> None:
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        if self.schedule not in SCHEDULES:
            raise ValueError(f"unknown lr schedule {self.schedule!r}; expected one of {SCHEDULES}")
        if len(self.betas) != 2 or not all(0.0 <= b < 1.0 for b in self.betas):
            raise ValueError(f"betas {list(self.betas)}: expected two numbers in [0, 1)")
        if not 0.0 <= self.floor <= 1.0:
            raise ValueError(f"floor {self.floor}: the last step's rate is a fraction of the peak, in [0, 1]")
        if not self.lr > 0:
            raise ValueError(f"lr={self.lr}: must be > 0")
        if self.weight_decay < 0:
            raise ValueError(f"weight_decay={self.weight_decay}: must be >= 0")
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps={self.warmup_steps}: must be >= 0")


def no_weight_decay_names(module: nn.Module) -> set[str]:
    """Full names of the parameters that submodules list in their ``no_weight_decay()``."""
    names = set()
    for prefix, sub in module.named_modules():
        if hasattr(sub, "no_weight_decay"):
            names |= {f"{prefix}.{n}" if prefix else n for n in sub.no_weight_decay()}
    return names


def own_learning_rates(module: nn.Module, total_steps: int) -> dict[str, float]:
    """Full names of the parameters that submodules give a learning rate of their own, and those rates."""
    rates = {}
    for prefix, sub in module.named_modules():
        if hasattr(sub, "own_learning_rates"):
            rates |= {f"{prefix}.{n}" if prefix else n: lr for n, lr in sub.own_learning_rates(total_steps).items()}
    return rates


def param_groups(
    module: nn.Module, weight_decay: float, decay_vectors: bool = False, own_rates: dict[str, float] | None = None
) -> list[dict]:
    """Trainable parameters split into a decayed and an undecayed group, and one group per parameter
    with a rate of its own in ``own_rates`` (see the module docstring)."""
    skip, own_rates = no_weight_decay_names(module), own_rates or {}
    decay, no_decay, own = [], [], []
    for name, p in module.named_parameters():
        if not p.requires_grad:
            continue
        if name in own_rates:
            own.append({"params": [p], "weight_decay": 0.0, "lr": float(own_rates[name])})
            continue
        exempt = not decay_vectors and (p.ndim < 2 or name in skip)
        (no_decay if exempt else decay).append(p)
    if unknown := sorted(set(own_rates) - {n for n, p in module.named_parameters() if p.requires_grad}):
        raise ValueError(f"learning rates of their own for {unknown}, which are not trainable parameters")
    groups = [{"params": decay, "weight_decay": weight_decay}]
    return groups + ([{"params": no_decay, "weight_decay": 0.0}] if no_decay else []) + own


def lr_factor(step: int, total: int, warmup: int, schedule: str, floor: float = 0.0) -> float:
    """The multiplier of the peak rate at optimiser step ``step`` of ``total``."""
    warmup = min(int(warmup), total // 2)
    if step < warmup:
        return (step + 1) / warmup
    if schedule == "constant":
        return 1.0
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))


def configure_optimizer(module: nn.Module, cfg: OptimConfig, total_steps: int) -> dict:
    """``configure_optimizers``'s return value: AdamW and, unless flat, a per-step LambdaLR."""
    total = max(1, int(total_steps))
    groups = param_groups(module, cfg.weight_decay, cfg.decay_vectors, own_learning_rates(module, total))
    opt = torch.optim.AdamW(groups, lr=cfg.lr, betas=cfg.betas)
    if cfg.schedule == "constant" and cfg.warmup_steps == 0:
        return {"optimizer": opt}
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda step: lr_factor(step, total, cfg.warmup_steps, cfg.schedule, cfg.floor)
    )
    return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}
