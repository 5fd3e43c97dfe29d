"""``WorldModelPretraining``: learn the embedded world model by predicting the next 2 s of BEV."""

from __future__ import annotations

import lightning as L
import torch
import torch.nn.functional as F

from walt.world_model.model import BevWorldModel, WorldModelConfig

LAYERS = ("vehicles", "ego", "red_lights")


class WorldModelPretraining(L.LightningModule):
    """BCE on the future dynamic layers (+0.5 ... +2.0 s); IoU per layer on val."""

    def __init__(
        self, model: dict, lr: float = 1e-3, weight_decay: float = 0.01, pos_weight: float = 5.0, warmup_steps: int = 50
    ):
        super().__init__()
        self.save_hyperparameters()
        self.net = BevWorldModel(WorldModelConfig(**model))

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
        pred = (logits > 0).reshape(n, -1, len(LAYERS), *logits.shape[-2:])  # (B, T, 3, H, W)
        target = batch["future"].bool().reshape(pred.shape)
        for k, name in enumerate(LAYERS):
            inter = (pred[:, :, k] & target[:, :, k]).sum()
            union = (pred[:, :, k] | target[:, :, k]).sum().clamp_min(1)
            self.log(f"val/iou_{name}", inter / union, sync_dist=True, batch_size=n)

    def configure_optimizers(self):
        opt = torch.optim.AdamW(self.parameters(), lr=self.hparams.lr, weight_decay=self.hparams.weight_decay)
        total = max(int(self.trainer.estimated_stepping_batches), 1)
        warm = min(self.hparams.warmup_steps, total // 2)

        def schedule(step: int) -> float:  # linear warm-up, then cosine to 5%
            if step < warm:
                return (step + 1) / warm
            progress = (step - warm) / max(total - warm, 1)
            return 0.05 + 0.95 * 0.5 * (1 + torch.cos(torch.tensor(progress * torch.pi)).item())

        return {
            "optimizer": opt,
            "lr_scheduler": {"scheduler": torch.optim.lr_scheduler.LambdaLR(opt, schedule), "interval": "step"},
        }
