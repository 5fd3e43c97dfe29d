"""The training objectives as loss objects: each returns its named terms and their weighted total.

``TokenizerObjective`` is Stage 1's loss (WALT paper, Eq. for L_Stage1):
``lambda_rec * L_rec`` (``REC_LOSSES``) plus, by objective, ``lambda_align * L_WALT`` (walt) or
``lambda_pred * L_pred + lambda_sigreg' * SIGReg`` (jepa, JEPA-Traj). ``PlannerObjective`` is
Stage 2's: the rectified-flow loss plus, for REPA-Traj, ``weight * (1 - cos)`` between the
projected trajectory stream and the frozen JEPA-Traj tokenizer's z_sem. A task calls the
objective, logs every term and optimises ``total``; the objectives hold no Lightning state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from walt.experiments import OBJECTIVES, REC_LOSSES
from walt.models.alignment import WALTAlignment, retrieval_accuracy
from walt.models.distributed import all_gather_no_grad
from walt.models.flow import RectifiedFlow
from walt.models.jepa import NUM_ANCHORS, JEPAPredictor, random_directions, scene_poses, sigreg_global, windows
from walt.models.kinematics import kinematic_l1
from walt.models.repa import REPAProjector, group_tokens, repa_loss
from walt.models.targets import TrajectoryTarget
from walt.models.tokenizer import TokenizerConfig, TrajectoryTokenizer
from walt.utils.keyed_random import KeyedRandom, keyed_generator

# L_rec's readings (REC_LOSSES). The paper writes L_rec = E_A ||A_hat - A||_1: the l1 norm of a
# trajectory's error, its P x 3 entries in their own units (metres, radians), averaged over
# trajectories ("paper", the default: the norm is of A, which the paper gives in metres and radians).
# "normalized" is the mean absolute error of the coordinates standardised per waypoint and channel:
# smaller by 24 entries times their spread (40-68x on the embedded default), and 1 cm of lateral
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
    """Stage 1's loss for ``objective`` in ``OBJECTIVES``; its trainable parts (WALT's projector and
    logit scale, JEPA-Traj's predictor) are submodules, optimised with the tokenizer."""

    def __init__(
        self,
        objective: str,
        tokenizer: TokenizerConfig,
        *,
        lambda_rec: float,
        lambda_align: float,
        align: dict,
        jepa: dict,
        seed: int,
        rec_loss: str = "paper",
        lambda_kinematics: float = 0.0,
        teacher_channels: int | None = None,
        teacher_tokens: int | None = None,
        global_batch: int | None = None,
    ):
        """``lambda_kinematics`` > 0 (ours, beyond the paper) adds the l1 error of the reconstruction's
        EC signals (accelerations, jerks, yaw rates, yaw accelerations; ``walt.models.kinematics``), each
        in units of its EC threshold, to L_rec's poses."""
        super().__init__()
        if objective not in OBJECTIVES:
            raise ValueError(f"unknown Stage 1 objective {objective!r}; expected one of {OBJECTIVES}")
        if rec_loss not in REC_LOSSES:
            raise ValueError(f"unknown reconstruction loss {rec_loss!r}; expected one of {REC_LOSSES}")
        self.objective, self.p_sem = objective, tokenizer.p_sem
        self.lambda_rec, self.rec_loss, self.lambda_kinematics = float(lambda_rec), rec_loss, float(lambda_kinematics)
        self.mask_random = KeyedRandom(seed, "sem_mask")
        self.alignment = self.predictor = None
        if objective == "walt":
            if teacher_channels is None:
                raise ValueError("walt's L_WALT needs the world model's token width (teacher_channels)")
            self.lambda_align = float(lambda_align)
            self.alignment = WALTAlignment(
                tokenizer.sem_channels, teacher_channels, teacher_tokens=teacher_tokens, **align
            )
        if objective == "jepa":
            if global_batch is None:
                raise ValueError("JEPA-Traj's SIGReg weight needs the global batch size")
            self.seed, self.jepa = int(seed), {k: v for k, v in jepa.items() if k != "predictor"}
            self.predictor = JEPAPredictor(tokenizer.sem_channels, tokenizer.num_tokens, **jepa["predictor"])
            self.offset_random = KeyedRandom(seed, "jepa_offset")
            self.anchor_random = KeyedRandom(seed, "jepa_anchor")
            # SIGReg's statistic grows with N: keep lambda * N at its value for the recorded batch size
            self.sigreg_weight = jepa["lambda_sigreg"] * jepa["sigreg_reference_batch"] / global_batch

    # ------------------------------------------------------------------ terms

    def reconstruct(self, tokenizer: TrajectoryTokenizer, batch: dict, epoch: int | None) -> tuple[dict, dict]:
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

    def alignment_terms(self, batch: dict, z_sem: torch.Tensor) -> tuple[dict, dict]:
        """L_WALT and its two directions, and (logged only) retrieval accuracy and alpha."""
        a = self.alignment(z_sem, batch["wm_tokens"])
        stats = {
            f"retrieval_{k}": v
            for k, v in retrieval_accuracy(a["u_all"], a["h_all"], all_gather_no_grad(batch["log_idx"])).items()
        }
        stats["alpha"] = self.alignment.logit_scale.exp().detach()
        losses = {"walt": a["loss"], "walt_s2t": a["student_to_teacher"], "walt_t2s": a["teacher_to_student"]}
        return losses, stats

    def jepa_windows(self, batch: dict, epoch: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Earlier and later windows (B, 8, 3) and their offset Delta (B,) in frames, keyed per sample."""
        idx = batch["scene_idx"]
        u_offset = self.offset_random.uniform(epoch, idx, dtype=torch.float64)
        offset = 1 + (u_offset * (NUM_ANCHORS - 1)).long().clamp_max(NUM_ANCHORS - 2)  # 1 ... 5
        u_anchor = self.anchor_random.uniform(epoch, idx, dtype=torch.float64)
        first = (u_anchor * (NUM_ANCHORS - offset)).long()  # 0 ... 5 - Delta
        poses = scene_poses(batch["history"], batch["future"])
        return windows(poses, first), windows(poses, first + offset), offset

    def jepa_terms(self, tokenizer: TrajectoryTokenizer, batch: dict, epoch: int, step: int) -> dict:
        early, late, offset = self.jepa_windows(batch, epoch)
        z1, _ = tokenizer.encode(early)
        z2, _ = tokenizer.encode(late)
        pred = F.mse_loss(self.predictor(z1, offset), z2)
        gen = keyed_generator(self.seed, "sigreg", step)  # the same directions on every rank
        j = self.jepa
        dirs = random_directions(z1.shape[-1], j["slices"], gen, z1.device)
        stat = torch.stack(
            [sigreg_global(z[:, k], dirs, j["knots"], j["t_max"]) for z in (z1, z2) for k in range(z.shape[1])]
        ).mean()
        return {"jepa_pred": pred, "sigreg": stat}

    # ------------------------------------------------------------------ the loss

    def forward(self, tokenizer: TrajectoryTokenizer, batch: dict, epoch: int, step: int) -> tuple[Terms, dict]:
        """The training loss of one batch, and the tokenizer's output."""
        out, rec = self.reconstruct(tokenizer, batch, epoch)
        terms = Terms(self.reconstruction_total(rec), dict(rec))
        if self.alignment is not None:
            losses, terms.stats = self.alignment_terms(batch, out["z_sem"])
            terms.losses |= losses
            terms.total = terms.total + self.lambda_align * losses["walt"]
        if self.predictor is not None:
            jepa = self.jepa_terms(tokenizer, batch, epoch, step)
            terms.losses |= jepa
            terms.total = (
                terms.total + self.jepa["lambda_pred"] * jepa["jepa_pred"] + self.sigreg_weight * jepa["sigreg"]
            )
        return terms, out

    @torch.no_grad()
    def validate(self, tokenizer: TrajectoryTokenizer, batch: dict) -> tuple[Terms, dict]:
        """Validation terms (no masking, no JEPA windows): rec, and L_WALT with its stats for walt."""
        out, rec = self.reconstruct(tokenizer, batch, None)
        terms = Terms(self.reconstruction_total(rec), dict(rec))
        if self.alignment is not None:
            losses, terms.stats = self.alignment_terms(batch, out["z_sem"])
            terms.losses["walt"] = losses["walt"]
        return terms, out

    def after_step(self) -> None:
        if self.alignment is not None:
            self.alignment.clamp_()  # after the optimiser step, as CLIP does


class PlannerObjective(nn.Module):
    """The rectified-flow loss of a planner target, plus REPA-Traj when ``repa`` has a weight > 0."""

    def __init__(
        self, flow: RectifiedFlow, stream: tuple[int, int], repa: dict | None = None, tokenizer: dict | None = None
    ):
        """``stream``: (tokens L, width H) of the planner's trajectory stream, which REPA-Traj projects."""
        super().__init__()
        self.flow = flow
        self.teacher = self.projector = None
        self.repa_weight = float((repa or {}).get("weight", 0.0))
        if self.repa_weight > 0:
            if tokenizer is None:
                raise ValueError("REPA-Traj needs the frozen JEPA-Traj tokenizer's config")
            self.teacher = TrajectoryTokenizer(TokenizerConfig(**tokenizer)).requires_grad_(False).eval()
            k, (length, width) = self.teacher.cfg.num_tokens, stream
            self.projector = REPAProjector(width * (length // k), self.teacher.cfg.sem_channels, repa["hidden"])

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
