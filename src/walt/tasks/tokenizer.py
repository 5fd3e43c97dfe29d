"""Stage 1 LightningModules: ``TokenizerPretraining`` (ae, walt) and ``JEPATrajPretraining`` (jepa, repa)."""

from __future__ import annotations

import math

import lightning as L
import torch
import torch.nn.functional as F

from walt.models.alignment import WALTAlignment, retrieval_accuracy
from walt.models.distributed import all_gather_no_grad
from walt.models.jepa import NUM_ANCHORS, JEPAPredictor, random_directions, scene_poses, sigreg_global, windows
from walt.models.tokenizer import TokenizerConfig, TrajectoryTokenizer
from walt.utils.keyed_random import KeyedRandom, keyed_generator


def trajectory_errors(pred: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
    """ADE and FDE (m) over the waypoints' (x, y), heading error (deg): (B, P, 3) each -> scalars."""
    dist = (pred[..., :2] - target[..., :2]).norm(dim=-1)  # (B, P)
    dh = torch.atan2(torch.sin(pred[..., 2] - target[..., 2]), torch.cos(pred[..., 2] - target[..., 2]))
    return {"ade": dist.mean(), "fde": dist[:, -1].mean(), "heading_deg": dh.abs().mean() * 180.0 / math.pi}


class TokenizerPretraining(L.LightningModule):
    """lambda_rec * L1 + lambda_align * L_WALT (lambda_align = 0 is the plain autoencoder, ``ae``)."""

    def __init__(
        self,
        model: dict,
        lambda_rec: float = 1.0,
        lambda_align: float = 0.0,
        align: dict | None = None,
        teacher_channels: int | None = None,
        lr: float = 1e-4,
        weight_decay: float = 0.01,
        seed: int = 0,
    ):
        super().__init__()
        self.save_hyperparameters()
        self.tokenizer = TrajectoryTokenizer(TokenizerConfig(**model))
        self.alignment = None
        if lambda_align > 0:
            if teacher_channels is None:
                raise ValueError("L_WALT needs the world model's token width (teacher_channels)")
            self.alignment = WALTAlignment(self.tokenizer.cfg.sem_channels, teacher_channels, **(align or {}))
        self.mask_random = KeyedRandom(seed, "sem_mask")

    def setup(self, stage: str) -> None:
        dm = getattr(self.trainer, "datamodule", None)
        if stage == "fit" and dm is not None:  # normalisation from the train split only
            train = torch.from_numpy(dm.datasets["train"].index.arrays["trajectory"])
            self.tokenizer.set_normalization(train.to(self.device))

    # ------------------------------------------------------------------ terms

    def _reconstruct(self, batch, train: bool) -> tuple[dict, torch.Tensor]:
        traj = batch["trajectory"]
        mask = None
        if train:
            mask = self.mask_random.bernoulli(self.tokenizer.cfg.p_sem, self.current_epoch, batch["scene_idx"])
        out = self.tokenizer(traj, mask)
        return out, F.l1_loss(out["recon_n"], self.tokenizer.normalize(traj))

    def _alignment_terms(self, batch, out, prefix: str) -> dict[str, torch.Tensor]:
        a = self.alignment(out["z_sem"], batch["wm_tokens"])
        groups = all_gather_no_grad(batch["log_idx"])
        for name, value in retrieval_accuracy(a["u_all"], a["h_all"], groups).items():
            self.log(f"{prefix}/retrieval_{name}", value, batch_size=len(batch["trajectory"]))
        self.log(f"{prefix}/alpha", self.alignment.logit_scale.exp(), batch_size=len(batch["trajectory"]))
        return {"walt": a["loss"], "walt_s2t": a["student_to_teacher"], "walt_t2s": a["teacher_to_student"]}

    def extra_terms(self, batch, out) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """Terms a subclass adds to the training loss: (named terms to log, weighted sum)."""
        return {}, torch.zeros((), device=self.device)

    # ------------------------------------------------------------------ steps

    def training_step(self, batch, batch_idx):
        out, rec = self._reconstruct(batch, train=True)
        loss = self.hparams.lambda_rec * rec
        terms = {"rec": rec}
        if self.alignment is not None:
            align = self._alignment_terms(batch, out, "train")
            terms |= align
            loss = loss + self.hparams.lambda_align * align["walt"]
        extra, weighted = self.extra_terms(batch, out)
        terms |= extra
        loss = loss + weighted
        n = len(batch["trajectory"])
        for name, value in terms.items():
            self.log(f"train/{name}", value, sync_dist=True, batch_size=n)  # global-batch means under DDP
        self.log("train/loss", loss, prog_bar=True, sync_dist=True, batch_size=n)
        return loss

    def validation_step(self, batch, batch_idx):
        out, rec = self._reconstruct(batch, train=False)
        n = len(batch["trajectory"])
        self.log("val/rec", rec, sync_dist=True, batch_size=n)
        recon = self.tokenizer.denormalize(out["recon_n"])
        for name, value in trajectory_errors(recon, batch["trajectory"]).items():
            self.log(f"val/{name}", value, sync_dist=True, prog_bar=name == "ade", batch_size=n)
        if self.alignment is not None:
            with torch.no_grad():
                self.log("val/walt", self._alignment_terms(batch, out, "val")["walt"], sync_dist=True, batch_size=n)

    def on_train_batch_end(self, outputs, batch, batch_idx) -> None:
        if self.alignment is not None:
            self.alignment.clamp_()  # after the optimiser step, as CLIP does

    def configure_optimizers(self):
        decay, no_decay = [], []
        for name, p in self.named_parameters():
            if not p.requires_grad:
                continue
            (no_decay if p.ndim < 2 or name.endswith("pos") or "logit_scale" in name else decay).append(p)
        return torch.optim.AdamW(
            [{"params": decay, "weight_decay": self.hparams.weight_decay}, {"params": no_decay, "weight_decay": 0.0}],
            lr=self.hparams.lr,
        )


class JEPATrajPretraining(TokenizerPretraining):
    """Reconstruction plus JEPA-Traj: lambda_pred * l2(predicted, later z_sem) + lambda_sigreg * SIGReg."""

    def __init__(
        self,
        model: dict,
        jepa: dict,
        global_batch: int,
        lambda_rec: float = 1.0,
        lr: float = 1e-4,
        weight_decay: float = 0.01,
        seed: int = 0,
    ):
        super().__init__(model, lambda_rec=lambda_rec, lambda_align=0.0, lr=lr, weight_decay=weight_decay, seed=seed)
        self.save_hyperparameters()
        cfg = self.tokenizer.cfg
        self.predictor = JEPAPredictor(cfg.sem_channels, cfg.num_tokens, **jepa.get("predictor", {}))
        self.offset_random = KeyedRandom(seed, "jepa_offset")
        self.anchor_random = KeyedRandom(seed, "jepa_anchor")
        # SIGReg's statistic grows with N: keep lambda * N at its value for the recorded batch size
        self.sigreg_weight = jepa["lambda_sigreg"] * jepa["sigreg_reference_batch"] / global_batch

    def jepa_windows(self, batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Earlier and later windows (B, 8, 3) and their offset Delta (B,) in frames, keyed per sample."""
        idx, epoch = batch["scene_idx"], self.current_epoch
        u_offset = self.offset_random.uniform(epoch, idx, dtype=torch.float64)
        offset = 1 + (u_offset * (NUM_ANCHORS - 1)).long().clamp_max(NUM_ANCHORS - 2)  # 1 ... 5
        u_anchor = self.anchor_random.uniform(epoch, idx, dtype=torch.float64)
        first = (u_anchor * (NUM_ANCHORS - offset)).long()  # 0 ... 5 - Delta
        poses = scene_poses(batch["history"], batch["future"])
        return windows(poses, first), windows(poses, first + offset), offset

    def extra_terms(self, batch, out):
        early, late, offset = self.jepa_windows(batch)
        z1, _ = self.tokenizer.encode(early)
        z2, _ = self.tokenizer.encode(late)
        pred = F.mse_loss(self.predictor(z1, offset), z2)
        gen = keyed_generator(self.hparams.seed, "sigreg", self.global_step)  # the same directions on every rank
        j = self.hparams.jepa
        dirs = random_directions(z1.shape[-1], j["slices"], gen, z1.device)
        stat = torch.stack(
            [sigreg_global(z[:, k], dirs, j["knots"], j["t_max"]) for z in (z1, z2) for k in range(z.shape[1])]
        ).mean()
        weighted = j["lambda_pred"] * pred + self.sigreg_weight * stat
        return {"jepa_pred": pred, "sigreg": stat}, weighted
