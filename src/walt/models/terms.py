"""Stage 1's loss-term plug-ins: what a term beside L_rec is, and what it is given.

A term is an ``nn.Module`` (its trainable parts — WALT's projector and logit scale, JEPA-Traj's
predictor — are submodules, optimised with the tokenizer) named in an objective's YAML
(``conf/tokenizer/objective/<name>.yaml``: ``terms: {<name>: {_target_: <class>, ...}}``). Its class
says what it reads and how its settings are checked:

- ``config_class``: a dataclass of its settings (checked at start-up; ``__post_init__`` holds the rules);
- ``needs``: the batch fields it reads beyond ``trajectory`` and ``scene_idx`` (``"wm_tokens"`` makes the
  stage load the world model's tokens and key on them);
- ``frames``: ``(history, future)`` frames the data must have, where it needs them (JEPA-Traj's windows).

It is built as ``Term(context, **settings)`` and returns :class:`TermResult` from ``forward`` (training)
and ``validate`` (no masking, no random draws; ``None``: nothing to log on val).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import torch
from torch import nn


@dataclass(frozen=True)
class TermContext:
    """What a term is built with besides its own settings."""

    tokenizer: object  # the tokenizer's config: sem_channels, num_tokens, ...
    seed: int
    global_batch: int
    teacher_shape: tuple[int, int] | None = None  # (M, d_w) of the world model's tokens, for terms that read them


@dataclass
class TermResult:
    """``losses``: named unweighted terms; ``weights``: the weight of each optimised one (added to the
    objective's total in this order); ``stats``: values only logged."""

    losses: dict[str, torch.Tensor] = field(default_factory=dict)
    weights: dict[str, float] = field(default_factory=dict)
    stats: dict[str, torch.Tensor] = field(default_factory=dict)


class LossTerm(nn.Module, abc.ABC):
    """The base of a Stage 1 loss term (see the module docstring)."""

    config_class: type | None = None
    needs: tuple[str, ...] = ()
    frames: tuple[int, int] | None = None

    def setup(self, train) -> None:
        """Called once with the train split's ``SceneDataset`` before fitting (statistics from train only)."""

    @abc.abstractmethod
    def forward(self, tokenizer, batch: dict, out: dict, epoch: int, step: int) -> TermResult:
        """The term's losses on a training batch (``out``: the tokenizer's output on it)."""

    def validate(self, tokenizer, batch: dict, out: dict) -> TermResult | None:
        return None

    def after_step(self) -> None:
        """Called after each optimiser step (e.g. to clamp a parameter, as CLIP clamps its logit scale)."""


def find_term(objective, cls: type) -> LossTerm | None:
    """The objective's first term of class ``cls`` (e.g. ``AlignmentTerm``), or ``None``."""
    return next((t for t in objective.terms.values() if isinstance(t, cls)), None)


def reads_tokens(term_classes) -> bool:
    """Whether any of these term classes reads the world model's tokens."""
    return any("wm_tokens" in getattr(c, "needs", ()) for c in term_classes)
