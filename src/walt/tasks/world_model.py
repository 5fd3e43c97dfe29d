"""``WorldModelPretraining``: learn the embedded world model by predicting the next 2 s of BEV."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from hydra.utils import instantiate

from walt.tasks.base import TrainingTask
from walt.world_model.bev import DYNAMIC


class WorldModelPretraining(TrainingTask):
    """BCE on the future dynamic layers (+0.5 ... +2.0 s), positives weighted by ``pos_weight``; IoU
    per layer on val. ``model``: the world model's config (``_target_`` and arguments)."""

    networks = ("net",)

    def __init__(self, model: dict, pos_weight: float, optim: dict):
        super().__init__()
        self.save_hyperparameters()
        self.net = instantiate(model)

    def _loss(self, batch) -> tuple[torch.Tensor, torch.Tensor]:
        logits = self.net(batch["bev"])  # (B, 12, H, W)
        weight = torch.tensor(self.hparams.pos_weight, device=logits.device)
        return F.binary_cross_entropy_with_logits(logits, batch["future"], pos_weight=weight), logits

    def training_step(self, batch, batch_idx):
        loss, _ = self._loss(batch)
        self.log("train/loss", loss, prog_bar=True, batch_size=len(batch["bev"]))
        return loss

    def validation_step(self, batch, batch_idx):
        loss, logits = self._loss(batch)
        n = len(batch["bev"])
        self.log("val/loss", loss, prog_bar=True, sync_dist=True, batch_size=n)
        pred = (logits > 0).reshape(n, -1, len(DYNAMIC), *logits.shape[-2:])  # (B, T, 3, H, W)
        target = batch["future"].bool().reshape(pred.shape)
        for k, name in enumerate(DYNAMIC):
            inter = (pred[:, :, k] & target[:, :, k]).sum()
            union = (pred[:, :, k] | target[:, :, k]).sum().clamp_min(1)
            self.log(f"val/iou_{name}", inter / union, sync_dist=True, batch_size=n)
