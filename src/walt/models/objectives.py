"""The training objectives as loss objects: each returns its named terms and their weighted total.

``TokenizerObjective`` is Stage 1's loss (WALT paper, Eq. for L_Stage1): ``lambda_rec * L_rec``
(``REC_LOSSES``) plus the objective's loss-term plug-ins (``walt.models.terms``): L_WALT for walt
(``walt.models.alignment.AlignmentTerm``), JEPA-Traj for jepa (``walt.models.jepa.JEPATrajTerm``), none
for ae. ``PlannerObjective`` is Stage 2's: the rectified-flow loss plus, with REPA-Traj's settings (the
repa objective), ``weight * (1 - cos)`` between the projected trajectory stream and the frozen JEPA-Traj
tokenizer's z_sem. A task calls the objective, logs every term and optimises ``total``; the objectives hold
no Lightning state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from walt.models.flow import RectifiedFlow
from walt.models.kinematics import kinematic_l1
from walt.models.repa import REPAConfig, REPAProjector, group_tokens, repa_loss
from walt.models.targets import TrajectoryTarget
from walt.models.terms import LossTerm
from walt.models.tokenizer import build_tokenizer
from walt.utils.keyed_random import KeyedRandom

REC_LOSSES = ("paper", "normalized")  # readings of Stage 1's L_rec (tokenizer.rec_loss)

# L_rec's readings (REC_LOSSES). The paper writes L_rec = E_A ||A_hat - A||_1: the l1 norm of a
# trajectory's error, its P x 3 entries in their own units (metres, radians), averaged over
# trajectories ("paper", the default: the norm is of A, which the paper gives in metres and radians).
# "normalized" is the mean absolute error of the coordinates standardised per waypoint and channel:
# smaller by 24 entries times their spread, and 1 cm of lateral
# error at 0.5 s weighs as much as metres at 4 s.


@dataclass
class Terms:
    """``losses``: the named loss terms (unweighted); ``stats``: values only logged; ``total``: what is optimised."""

    total: torch.Tensor
    losses: dict[str, torch.Tensor] = field(default_factory=dict)
    stats: dict[str, torch.Tensor] = field(default_factory=dict)

    def logged(self) -> dict[str, torch.Tensor]:
        return {**self.losses, **self.stats, "loss": self.total}


class TokenizerObjective(nn.Module):
    """Stage 1's loss: the reconstruction term plus ``terms`` (name -> :class:`~walt.models.terms.LossTerm`),
    each term's weighted losses added in order; the terms' trainable parts are optimised with the tokenizer."""

    def __init__(
        self,
        p_sem: float,
        seed: int,
        terms: dict[str, LossTerm] | None = None,
        *,
        lambda_rec: float = 1.0,
        rec_loss: str = "paper",
        lambda_kinematics: float = 0.0,
    ):
        """``lambda_kinematics`` > 0 (ours, beyond the paper) adds the l1 error of the reconstruction's
        EC signals (accelerations, jerks, yaw rates, yaw accelerations; ``walt.models.kinematics``), each
        in units of its EC threshold, to L_rec's poses."""
        super().__init__()
        if rec_loss not in REC_LOSSES:
            raise ValueError(f"unknown reconstruction loss {rec_loss!r}; expected one of {REC_LOSSES}")
        self.p_sem = p_sem
        self.lambda_rec, self.rec_loss, self.lambda_kinematics = float(lambda_rec), rec_loss, float(lambda_kinematics)
        self.mask_random = KeyedRandom(seed, "sem_mask")
        self.terms = nn.ModuleDict(terms or {})

    # ------------------------------------------------------------------ the reconstruction term

    def reconstruct(self, tokenizer: nn.Module, batch: dict, epoch: int | None) -> tuple[dict, dict]:
        """Encode and decode the trajectory (z_sem masked per sample when ``epoch`` is given: training);
        the reconstruction terms ``rec`` (and ``kinematics`` when it has a weight)."""
        traj = batch["trajectory"]
        mask = None if epoch is None else self.mask_random.bernoulli(self.p_sem, epoch, batch["scene_idx"])
        out = tokenizer(traj, mask)
        if self.rec_loss == "paper":
            recon = tokenizer.denormalize(out["recon_n"])
            terms = {"rec": (recon - traj).abs().flatten(1).sum(1).mean()}
        else:
            terms = {"rec": F.l1_loss(out["recon_n"], tokenizer.normalize(traj))}
        if self.lambda_kinematics > 0:
            terms["kinematics"] = kinematic_l1(tokenizer.denormalize(out["recon_n"]), traj)
        return out, terms

    def reconstruction_total(self, rec: dict) -> torch.Tensor:
        total = self.lambda_rec * rec["rec"]
        return total + self.lambda_kinematics * rec["kinematics"] if "kinematics" in rec else total

    # ------------------------------------------------------------------ the loss

    def forward(self, tokenizer: nn.Module, batch: dict, epoch: int, step: int) -> tuple[Terms, dict]:
        """The training loss of one batch, and the tokenizer's output."""
        out, rec = self.reconstruct(tokenizer, batch, epoch)
        terms = Terms(self.reconstruction_total(rec), dict(rec))
        for term in self.terms.values():
            result = term(tokenizer, batch, out, epoch, step)
            terms.losses |= result.losses
            terms.stats |= result.stats
            for name, weight in result.weights.items():
                terms.total = terms.total + weight * result.losses[name]
        return terms, out

    @torch.no_grad()
    def validate(self, tokenizer: nn.Module, batch: dict) -> tuple[Terms, dict]:
        """Validation terms: rec (no masking) and what each term reports on val."""
        out, rec = self.reconstruct(tokenizer, batch, None)
        terms = Terms(self.reconstruction_total(rec), dict(rec))
        for term in self.terms.values():
            if (result := term.validate(tokenizer, batch, out)) is not None:
                terms.losses |= result.losses
                terms.stats |= result.stats
        return terms, out

    def setup(self, train) -> None:
        for term in self.terms.values():
            term.setup(train)

    def after_step(self) -> None:
        for term in self.terms.values():
            term.after_step()


class PlannerObjective(nn.Module):
    """The rectified-flow loss of a planner target, plus REPA-Traj when ``repa`` (its settings) is given."""

    def __init__(
        self, flow: RectifiedFlow, stream: tuple[int, int], repa: dict | None = None, tokenizer: dict | None = None
    ):
        """``stream``: (tokens L, width H) of the planner's trajectory stream, which REPA-Traj projects;
        ``repa``: REPA-Traj's settings (``REPAConfig``; ``None``: the flow loss alone); ``tokenizer``: the
        frozen JEPA-Traj tokenizer's spec (its ``_target_`` and config)."""
        super().__init__()
        self.flow = flow
        self.teacher = self.projector = None
        self.repa = REPAConfig(**repa) if repa is not None else None
        self.repa_weight = self.repa.weight if self.repa is not None else 0.0
        if self.repa is not None:
            if tokenizer is None:
                raise ValueError("REPA-Traj needs the frozen JEPA-Traj tokenizer's config")
            self.teacher = build_tokenizer(tokenizer).requires_grad_(False).eval()
            k, (length, width) = self.teacher.cfg.num_tokens, stream
            self.projector = REPAProjector(width * (length // k), self.teacher.cfg.sem_channels, self.repa.hidden)

    def train(self, mode: bool = True):
        super().train(mode)
        if self.teacher is not None:
            self.teacher.eval()  # frozen
        return self

    def forward(self, net: nn.Module, target: TrajectoryTarget, batch: dict, epoch: int) -> Terms:
        z = target.encode(batch["trajectory"])
        t, eps = self.flow.draw(epoch, batch["scene_idx"], target.shape)
        z_t, t, velocity = self.flow.training_pair(z, eps, t)
        cond = net.encode_condition(batch["wm_tokens"].float(), batch["ego_status"])
        v, hidden = net(z_t, t, cond=cond, return_hidden=True)
        flow = F.mse_loss(v, velocity)
        if self.teacher is None:
            return Terms(flow, {"flow": flow})
        with torch.no_grad():
            z_sem = self.teacher.encode(batch["trajectory"])[0]  # (B, K, 24) of the ground truth
        repa = repa_loss(self.projector(group_tokens(hidden, self.teacher.cfg.num_tokens)), z_sem)
        return Terms(flow + self.repa_weight * repa, {"flow": flow, "repa": repa})
