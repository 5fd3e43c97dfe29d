"""L_WALT: a CLIP-style loss that aligns trajectory semantics with a frozen world model's tokens.

For student sample i (K projected semantic tokens) and teacher sample j (M world-model tokens),
the paper's score is the mean of all K*M token-pair cosines. That mean equals ``u_i . h_j`` with
``u_i`` the mean of sample i's *normalised* student tokens and ``h_j`` the mean of sample j's
normalised teacher tokens (the means are not normalised again), so S costs O(N^2 d), not
O(N^2 K M d). The symmetric cross-entropy is written for the global batch under DDP as
open_clip's local loss with gathered features: each rank scores its own rows against every
rank's columns, students gathered with gradients, teachers without, labels offset by rank.

Two settings go beyond the paper (ours): ``scale_reach`` (0.5 by default: the paper bounds alpha
but gives it no rate) and ``centre_teacher`` (off by default).

- ``scale_reach``: the logit scale s = ln alpha gets a learning rate of its own,
  ``ln(max_scale * init_temperature) / (scale_reach * total_steps)``. Adam moves a parameter by
  about its learning rate per step, so at the tokenizer's rate of 1e-4 s travels at most ~0.3 in
  a schedule of a few thousand steps and alpha stays near its start (the measured curves:
  experiments/results/stage1_curves.md); with its own rate it can reach its bound within
  ``scale_reach`` of the schedule, if the loss asks for it.
- ``centre_teacher``: the teacher tokens minus their per-position mean over the train split
  (``set_teacher_mean``) before they are normalised. A world model's tokens share a large
  scene-independent part (the final norm's bias, positional embeddings, empty cells), which makes
  every pair of scenes look alike to the cosine; centring leaves the part that tells scenes apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from walt.models.distributed import all_gather_grad, all_gather_no_grad, world
from walt.models.terms import LossTerm, TermContext, TermResult


def normalized_mean(tokens: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """(N, T, d) -> (N, d): the mean of the L2-normalised tokens, in float32 at least (float64 stays)."""
    dtype = torch.promote_types(tokens.dtype, torch.float32)
    return F.normalize(tokens.to(dtype), dim=-1, eps=eps).mean(dim=1)


def token_pair_similarity(student: torch.Tensor, teacher: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """S (N, N'): the mean over all K x M token pairs of the cosine between student (N, K, d) and teacher (N', M, d)."""
    return normalized_mean(student, eps) @ normalized_mean(teacher, eps).T


class WALTAlignment(nn.Module):
    """The projector g (z_sem -> d_w) and the learnable logit scale alpha = exp(s); ``teacher_tokens``
    (M) is needed with ``centre_teacher`` (the per-position mean is a buffer, so checkpoints carry it)."""

    def __init__(
        self,
        sem_channels: int,
        teacher_channels: int,
        hidden: int = 256,
        init_temperature: float = 0.07,
        max_scale: float = 100.0,
        eps: float = 1e-6,
        scale_reach: float | None = 0.5,
        centre_teacher: bool = False,
        teacher_tokens: int | None = None,
    ):
        super().__init__()
        self.projector = nn.Sequential(nn.Linear(sem_channels, hidden), nn.GELU(), nn.Linear(hidden, teacher_channels))
        self.init_log_scale = math.log(1.0 / init_temperature)
        self.logit_scale = nn.Parameter(torch.tensor(self.init_log_scale))
        self.max_log_scale = math.log(max_scale)
        self.eps = eps
        if scale_reach is not None and not 0.0 < float(scale_reach) <= 1.0:
            raise ValueError(f"scale_reach={scale_reach}: a fraction of the schedule, in (0, 1]")
        self.scale_reach = None if scale_reach is None else float(scale_reach)
        self.centre_teacher = bool(centre_teacher)
        if self.centre_teacher:
            if teacher_tokens is None:
                raise ValueError("centre_teacher needs the number of teacher tokens M (teacher_tokens)")
            self.register_buffer("teacher_mean", torch.zeros(int(teacher_tokens), teacher_channels))

    def own_learning_rates(self, total_steps: int) -> dict[str, float]:
        """The logit scale's own rate under ``scale_reach`` (``walt.models.optim``), else none."""
        if self.scale_reach is None:
            return {}
        distance = abs(self.max_log_scale - self.init_log_scale)  # from the start, also when resumed
        return {"logit_scale": distance / (self.scale_reach * max(1, int(total_steps)))}

    @torch.no_grad()
    def set_teacher_mean(self, mean: torch.Tensor) -> None:
        """The per-position mean (M, d_w) of the train split's teacher tokens (with ``centre_teacher``)."""
        if not self.centre_teacher:
            raise RuntimeError("set_teacher_mean: this alignment does not centre its teacher")
        self.teacher_mean.copy_(torch.as_tensor(mean, dtype=self.teacher_mean.dtype))

    @torch.no_grad()
    def clamp_(self) -> None:
        """Keep s in [0, ln max_scale] (call after every optimiser step)."""
        self.logit_scale.clamp_(0.0, self.max_log_scale)

    def student(self, z_sem: torch.Tensor) -> torch.Tensor:
        """(b, K, C_sem) -> (b, d_w) normalised-mean projected student."""
        return normalized_mean(self.projector(z_sem), self.eps)

    def teacher(self, wm_tokens: torch.Tensor) -> torch.Tensor:
        """(b, M, d_w) frozen world-model tokens -> (b, d_w) normalised mean (no gradient), centred per
        position first with ``centre_teacher``."""
        tokens = wm_tokens.detach()
        if self.centre_teacher:
            tokens = tokens.to(torch.promote_types(tokens.dtype, torch.float32)) - self.teacher_mean
        return normalized_mean(tokens, self.eps)

    def forward(self, z_sem: torch.Tensor, wm_tokens: torch.Tensor) -> dict[str, torch.Tensor]:
        """L_WALT over the global batch for this rank's (b, K, C_sem) students and (b, M, d_w) teachers.

        Returns ``loss`` (half the sum of both directions), ``student_to_teacher``, ``teacher_to_student``,
        and the gathered ``u_all``, ``h_all`` (for retrieval metrics).
        """
        u = self.student(z_sem)  # (b, d)
        h = self.teacher(wm_tokens)  # (b, d)
        return contrastive_loss(u, h, self.logit_scale.exp())


def contrastive_loss(u: torch.Tensor, h: torch.Tensor, scale: torch.Tensor) -> dict[str, torch.Tensor]:
    """Symmetric CE for this rank's students ``u`` (b, d) and teachers ``h`` (b, d) over the global batch."""
    size, rank = world()
    u_all = all_gather_grad(u)  # (W b, d), gradients reach every rank's students
    h_all = all_gather_no_grad(h)  # (W b, d), frozen teachers
    labels = torch.arange(u.shape[0], device=u.device) + rank * u.shape[0]
    s2t = F.cross_entropy(scale * u @ h_all.T, labels)  # each student against every teacher
    t2s = F.cross_entropy(scale * h @ u_all.T, labels)  # each teacher against every student
    return {
        "loss": 0.5 * (s2t + t2s),
        "student_to_teacher": s2t,
        "teacher_to_student": t2s,
        "u_all": u_all.detach(),
        "h_all": h_all,
    }


@torch.no_grad()
def retrieval_accuracy(
    u_all: torch.Tensor, h_all: torch.Tensor, groups: torch.Tensor | None = None, ks: tuple[int, ...] = (1, 5)
) -> dict[str, float]:
    """Trajectory -> scene retrieval over a batch: is sample i's own scene among its top-k teachers?

    With ``groups`` (e.g. log ids), other scenes of the same group are left out of the candidates,
    since neighbouring scenes of one log look alike.
    """
    scores = u_all.float() @ h_all.float().T  # (N, N)
    n = scores.shape[0]
    out = {}
    for name, s in (("", scores), ("_other_logs", None)):
        if name and groups is None:
            continue
        if name:
            same = groups[:, None] == groups[None, :]
            s = scores.masked_fill(same & ~torch.eye(n, dtype=torch.bool, device=scores.device), float("-inf"))
        rank = (s > s.diagonal()[:, None]).sum(dim=1)  # how many candidates beat the true scene
        for k in ks:
            out[f"top{k}{name}"] = float((rank < k).float().mean())
    return out


@dataclass(frozen=True)
class AlignmentConfig:
    """L_WALT's settings (``tokenizer.terms.align``): its weight and ``WALTAlignment``'s arguments."""

    lambda_align: float = 0.1  # (paper)
    hidden: int = 256
    init_temperature: float = 0.07
    max_scale: float = 100.0
    scale_reach: float | None = 0.5
    centre_teacher: bool = False

    def __post_init__(self) -> None:
        if self.lambda_align < 0:
            raise ValueError(f"lambda_align={self.lambda_align}: must be >= 0")
        if self.hidden < 1:
            raise ValueError(f"hidden={self.hidden}: must be >= 1")
        if not self.init_temperature > 0:
            raise ValueError(f"init_temperature={self.init_temperature}: must be > 0")
        if self.max_scale < 1:
            raise ValueError(f"max_scale={self.max_scale}: must be >= 1")
        if self.scale_reach is not None and not 0.0 < float(self.scale_reach) <= 1.0:
            raise ValueError(f"scale_reach={self.scale_reach}: a fraction of Stage 1's schedule, in (0, 1]")


class AlignmentTerm(LossTerm):
    """``lambda_align * L_WALT`` (the walt objective): z_sem aligned with the frozen world model's tokens;
    logs retrieval accuracy over the global batch (also without same-log neighbours) and alpha."""

    config_class = AlignmentConfig
    needs = ("wm_tokens", "log_idx")

    def __init__(self, context: TermContext, **settings):
        super().__init__()
        self.cfg = cfg = AlignmentConfig(**settings)
        if context.teacher_shape is None:
            raise ValueError("L_WALT needs the world model's token shape (M, d_w): the stage loads the tokens")
        tokens, channels = context.teacher_shape
        self.alignment = WALTAlignment(
            context.tokenizer.sem_channels,
            int(channels),
            hidden=cfg.hidden,
            init_temperature=cfg.init_temperature,
            max_scale=cfg.max_scale,
            scale_reach=cfg.scale_reach,
            centre_teacher=cfg.centre_teacher,
            teacher_tokens=int(tokens),
        )

    def setup(self, train) -> None:
        if self.alignment.centre_teacher:  # the teacher's per-position mean over the train split only
            self.alignment.set_teacher_mean(torch.from_numpy(train.token_mean()))

    def _terms(self, batch: dict, z_sem: torch.Tensor) -> TermResult:
        a = self.alignment(z_sem, batch["wm_tokens"])
        groups = all_gather_no_grad(batch["log_idx"])
        stats = {f"retrieval_{k}": v for k, v in retrieval_accuracy(a["u_all"], a["h_all"], groups).items()}
        stats["alpha"] = self.alignment.logit_scale.exp().detach()
        losses = {"align": a["loss"], "align_s2t": a["student_to_teacher"], "align_t2s": a["teacher_to_student"]}
        return TermResult(losses, {"align": self.cfg.lambda_align}, stats)

    def forward(self, tokenizer, batch: dict, out: dict, epoch: int, step: int) -> TermResult:
        return self._terms(batch, out["z_sem"])

    def validate(self, tokenizer, batch: dict, out: dict) -> TermResult:
        result = self._terms(batch, out["z_sem"])
        return TermResult({"align": result.losses["align"]}, {}, result.stats)

    def after_step(self) -> None:
        self.alignment.clamp_()  # after the optimiser step, as CLIP does
