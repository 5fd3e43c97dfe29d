"""Stage 1's LightningModule: the trajectory tokenizer trained with its ``TokenizerObjective``."""

from __future__ import annotations

import math

import torch
from hydra.utils import instantiate

from walt.models.objectives import TokenizerObjective
from walt.tasks.base import TrainingTask


def trajectory_errors(pred: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
    """ADE and FDE (m) over the waypoints' (x, y), heading error (deg): (B, P, 3) each -> scalars."""
    dist = (pred[..., :2] - target[..., :2]).norm(dim=-1)  # (B, P)
    dh = torch.atan2(torch.sin(pred[..., 2] - target[..., 2]), torch.cos(pred[..., 2] - target[..., 2]))
    return {"ade": dist.mean(), "fde": dist[:, -1].mean(), "heading_deg": dh.abs().mean() * 180.0 / math.pi}


class TokenizerTask(TrainingTask):
    """``model``: the tokenizer's config (``_target_`` and arguments); ``loss``: the objective's
    weights and settings (``TokenizerObjective``'s keyword arguments); ``optim``: ``OptimConfig``."""

    networks = ("tokenizer",)

    def __init__(
        self,
        model: dict,
        objective: str,
        loss: dict,
        optim: dict,
        seed: int,
        teacher_channels: int | None = None,
        teacher_tokens: int | None = None,
        global_batch: int | None = None,
    ):
        super().__init__()
        self.save_hyperparameters()
        self.tokenizer = instantiate(model)
        self.objective = TokenizerObjective(
            objective,
            self.tokenizer.cfg,
            seed=seed,
            teacher_channels=teacher_channels,
            teacher_tokens=teacher_tokens,
            global_batch=global_batch,
            **loss,
        )

    def setup(self, stage: str) -> None:
        dm = getattr(self.trainer, "datamodule", None)
        if stage == "fit" and dm is not None:  # normalisation (and the teacher's centre) from the train split only
            train = dm.dataset("train")
            self.tokenizer.set_normalization(torch.from_numpy(train.index.arrays["trajectory"]).to(self.device))
            alignment = self.objective.alignment
            if alignment is not None and alignment.centre_teacher:
                alignment.set_teacher_mean(torch.from_numpy(train.token_mean()))

    def training_step(self, batch, batch_idx):
        terms, _ = self.objective(self.tokenizer, batch, self.current_epoch, self.global_step)
        self.log_terms("train", terms, len(batch["trajectory"]))
        return terms.total

    def validation_step(self, batch, batch_idx):
        terms, out = self.objective.validate(self.tokenizer, batch)
        n = len(batch["trajectory"])
        errors = trajectory_errors(self.tokenizer.denormalize(out["recon_n"]), batch["trajectory"])
        for name, value in {**terms.losses, **errors}.items():
            self.log(f"val/{name}", value, sync_dist=True, prog_bar=name == "ade", batch_size=n)
        for name, value in terms.stats.items():
            self.log(f"val/{name}", value, batch_size=n)

    def optimizer_step(self, *args, **kwargs) -> None:
        super().optimizer_step(*args, **kwargs)
        # part of the step, not of a batch-end hook: a checkpoint taken after any batch holds it
        self.objective.after_step()
