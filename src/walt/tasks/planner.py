"""Stage 2 LightningModules: ``LatentPlanner`` (raw, ae, jepa, walt, blind) and ``REPATrajPlanner`` (repa)."""

from __future__ import annotations

import math
import warnings

import lightning as L
import numpy as np
import torch
from tqdm.auto import tqdm

from walt.models.flow import RectifiedFlow
from walt.models.planner import PlannerConfig, TrajDiT
from walt.models.repa import REPAProjector, group_tokens, repa_loss
from walt.models.targets import TrajectoryTarget
from walt.models.tokenizer import TokenizerConfig, TrajectoryTokenizer, load_tokenizer

# The frozen Stage 1 tokenizer stays in eval mode on purpose; Lightning warns about any such module.
warnings.filterwarnings("ignore", message=r"Found \d+ module\(s\) in eval mode at the start of training")

HORIZONS_S = (1, 2, 3, 4)  # open-loop L2 at these horizons (waypoints every 0.5 s from 0.5 s)


def open_loop_errors(pred: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
    """ADE, FDE and L2 at 1/2/3/4 s (m) of (B, 8, 3) plans against (B, 8, 3) targets, batch means."""
    dist = (pred[..., :2] - target[..., :2]).norm(dim=-1)  # (B, 8)
    out = {"ade": dist.mean(), "fde": dist[:, -1].mean()}
    for s in HORIZONS_S:
        out[f"l2_{s}s"] = dist[:, 2 * s - 1].mean()
    return out


class LatentPlanner(L.LightningModule):
    """Rectified flow on the planner target (``raw`` waypoints or a frozen tokenizer's ``latent``)."""

    def __init__(
        self,
        target: str,
        model: dict,
        tokenizer: dict | None = None,
        flow: dict | None = None,
        lr: float = 2e-4,
        weight_decay: float = 0.01,
        betas: tuple[float, float] = (0.9, 0.95),
        warmup_steps: int = 100,
        schedule: str = "cosine",
        seed: int = 0,
    ):
        super().__init__()
        self.save_hyperparameters()
        if target == "latent" and tokenizer is None:
            raise ValueError("a latent planner needs its Stage 1 tokenizer's config")
        stage1 = TrajectoryTokenizer(TokenizerConfig(**tokenizer)) if target == "latent" else None
        self.target = TrajectoryTarget(target, stage1)
        n, c = self.target.shape
        self.net = TrajDiT(PlannerConfig(num_tokens=n, in_channels=c, **model))
        flow = flow or {}
        self.flow = RectifiedFlow(seed, flow.get("steps", 10))
        self.sample_seed = int(flow.get("sample_seed", 0))

    # ------------------------------------------------------------------ Stage 1

    def frozen_tokenizers(self) -> list[TrajectoryTokenizer]:
        return [self.target.tokenizer] if self.target.tokenizer is not None else []

    def load_stage1(self, path) -> None:
        """Load the frozen Stage 1 tokenizer's weights (its config came with the hyperparameters)."""
        (tok,) = self.frozen_tokenizers()
        tok.load_state_dict(load_tokenizer(path).state_dict())

    def setup(self, stage: str) -> None:
        dm = getattr(self.trainer, "datamodule", None)
        if stage == "fit" and dm is not None:  # standardisation from the train split only
            train = torch.from_numpy(dm.dataset("train").index.arrays["trajectory"]).to(self.device)
            self.target.fit(train)

    # ------------------------------------------------------------------ flow

    def condition(self, batch) -> torch.Tensor:
        return self.net.encode_condition(batch["wm_tokens"].float(), batch["ego_status"])

    def flow_terms(self, batch, epoch: int) -> dict[str, torch.Tensor]:
        z = self.target.encode(batch["trajectory"])
        t, eps = self.flow.draw(epoch, batch["scene_idx"], self.target.shape)
        cond = self.condition(batch)
        return {"flow": self.flow.loss(lambda z_t, tt: self.net(z_t, tt, cond=cond), z, t, eps.to(z))}

    def losses(self, batch) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        terms = self.flow_terms(batch, self.current_epoch)
        return terms, terms["flow"]

    @torch.no_grad()
    def sample(self, batch, steps: int | None = None, sample_seed: int | None = None) -> torch.Tensor:
        """Sampled standardised targets (B, tokens, channels); the noise is keyed by (sample seed, scene)."""
        seed = self.sample_seed if sample_seed is None else sample_seed
        z0 = self.flow.plan_noise(seed, batch["scene_idx"], self.target.shape).to(self.device)
        cond = self.condition(batch)
        return self.flow.sample(lambda z, t: self.net(z, t, cond=cond), z0, steps)

    @torch.no_grad()
    def plan(self, batch, steps: int | None = None, sample_seed: int | None = None) -> torch.Tensor:
        """Sampled plans (B, 8, 3) in metres and radians (latents decoded by the frozen tokenizer)."""
        return self.target.decode(self.sample(batch, steps, sample_seed))

    # ------------------------------------------------------------------ steps

    def training_step(self, batch, batch_idx):
        terms, loss = self.losses(batch)
        n = len(batch["trajectory"])
        for name, value in terms.items():
            self.log(f"train/{name}", value, sync_dist=True, batch_size=n)  # global-batch means under DDP
        self.log("train/loss", loss, prog_bar=True, sync_dist=True, batch_size=n)
        return loss

    def validation_step(self, batch, batch_idx):
        n = len(batch["trajectory"])
        # the flow loss with draws fixed across epochs (epoch key 0), so its curve is comparable
        self.log("val/flow", self.flow_terms(batch, 0)["flow"], sync_dist=True, batch_size=n)
        for name, value in open_loop_errors(self.plan(batch), batch["trajectory"]).items():
            self.log(f"val/{name}", value, sync_dist=True, prog_bar=name == "ade", batch_size=n)

    def predict_step(self, batch, batch_idx):
        return {"token": list(batch["token"]), "poses": self.plan(batch).float().cpu()}

    # ------------------------------------------------------------------ test: the PDM score

    def attach_scorer(self, scorer) -> None:
        """Score ``trainer.test`` batches with a ``walt.eval.split.BatchScorer`` (PDMS and EPDMS per scene,
        de-duplicated across DDP ranks by ``scene_idx``); it is not part of the checkpoint."""
        from walt.eval.metric import PDMScore

        self.scorer = scorer
        self.pdm = PDMScore()

    def test_step(self, batch, batch_idx):
        if getattr(self, "scorer", None) is None:
            raise RuntimeError("trainer.test scores plans with the PDM score: call task.attach_scorer(...) first")
        plans = self.plan(batch)
        rows, states = self.scorer(list(batch["token"]), plans.double().cpu().numpy())
        self.pdm.update(batch["scene_idx"], rows, states)
        for name, value in open_loop_errors(plans, batch["trajectory"]).items():
            self.log(f"test/{name}", value, sync_dist=True, batch_size=len(plans))

    def on_test_epoch_end(self) -> None:
        for name, value in self.pdm.compute().items():  # already gathered over the ranks
            self.log(f"test/{name}", value.float(), rank_zero_only=True)
        self.pdm.reset()

    def configure_optimizers(self):
        decay, no_decay = [], []
        for name, p in self.named_parameters():
            if not p.requires_grad:
                continue
            (no_decay if p.ndim < 2 or name.endswith((".row", ".col")) else decay).append(p)
        hp = self.hparams
        opt = torch.optim.AdamW(
            [{"params": decay, "weight_decay": hp.weight_decay}, {"params": no_decay, "weight_decay": 0.0}],
            lr=hp.lr,
            betas=tuple(hp.betas),
        )
        if hp.schedule == "constant":
            return opt
        if hp.schedule != "cosine":
            raise ValueError(f"unknown lr schedule {hp.schedule!r}; expected 'cosine' or 'constant'")
        total = max(1, int(self.trainer.estimated_stepping_batches))
        warmup = min(int(hp.warmup_steps), total // 2)

        def factor(step: int) -> float:  # linear warm-up, then cosine to zero at the last step
            if step < warmup:
                return (step + 1) / warmup
            return 0.5 * (1 + math.cos(math.pi * min(1.0, (step - warmup) / max(1, total - warmup))))

        sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}


class REPATrajPlanner(LatentPlanner):
    """The raw planner plus REPA-Traj: repa_weight * (1 - cos) between the projected trajectory
    stream (after the last dual-stream block) and the frozen JEPA-Traj tokenizer's z_sem."""

    def __init__(
        self,
        model: dict,
        tokenizer: dict,
        repa: dict | None = None,
        flow: dict | None = None,
        lr: float = 2e-4,
        weight_decay: float = 0.01,
        betas: tuple[float, float] = (0.9, 0.95),
        warmup_steps: int = 100,
        schedule: str = "cosine",
        seed: int = 0,
    ):
        super().__init__("raw", model, tokenizer, flow, lr, weight_decay, betas, warmup_steps, schedule, seed)
        self.save_hyperparameters()
        repa = repa or {}
        self.teacher = TrajectoryTokenizer(TokenizerConfig(**tokenizer)).requires_grad_(False).eval()
        k = self.teacher.cfg.num_tokens
        h = self.net.cfg.hidden * (self.net.cfg.num_tokens // k)
        self.projector = REPAProjector(h, self.teacher.cfg.sem_channels, repa.get("hidden", 2048))
        self.repa_weight = float(repa.get("weight", 0.1))

    def frozen_tokenizers(self) -> list[TrajectoryTokenizer]:
        return [self.teacher]

    def train(self, mode: bool = True):
        super().train(mode)
        self.teacher.eval()  # frozen
        return self

    def repa_terms(self, batch, hidden: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            target = self.teacher.encode(batch["trajectory"])[0]  # z_sem (B, K, 24) of the ground truth
        projected = self.projector(group_tokens(hidden, self.teacher.cfg.num_tokens))  # (B, K, 24)
        return repa_loss(projected, target)

    def flow_terms(self, batch, epoch: int) -> dict[str, torch.Tensor]:
        z = self.target.encode(batch["trajectory"])
        t, eps = self.flow.draw(epoch, batch["scene_idx"], self.target.shape)
        cond = self.condition(batch)
        captured = {}

        def velocity(z_t, tt):
            v, captured["hidden"] = self.net(z_t, tt, cond=cond, return_hidden=True)
            return v

        flow = self.flow.loss(velocity, z, t, eps.to(z))
        return {"flow": flow, "repa": self.repa_terms(batch, captured["hidden"])}

    def losses(self, batch):
        terms = self.flow_terms(batch, self.current_epoch)
        return terms, terms["flow"] + self.repa_weight * terms["repa"]


def load_planner(ckpt, map_location="cpu") -> LatentPlanner:
    """A Stage 2 checkpoint as its own class (``REPATrajPlanner`` when it was trained with REPA-Traj)."""
    hparams = torch.load(ckpt, map_location="cpu", weights_only=False)["hyper_parameters"]
    cls = REPATrajPlanner if "repa" in hparams else LatentPlanner
    return cls.load_from_checkpoint(ckpt, map_location=map_location)


@torch.no_grad()
def plan_split(task: LatentPlanner, dataset, batch_size: int = 256, progress: bool = True) -> dict[str, np.ndarray]:
    """``{scene token: (8, 3) float32 poses}`` for every scene of a ``SceneDataset``, one process."""
    task.eval()
    device = task.device
    out: dict[str, np.ndarray] = {}
    starts = range(0, len(dataset), batch_size)
    for start in tqdm(starts, desc=f"planning {dataset.split}", unit="batch", disable=not progress):
        batch = dataset.__getitems__(list(range(start, min(start + batch_size, len(dataset)))))
        batch = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
        for token, poses in zip(batch["token"], task.plan(batch).float().cpu().numpy(), strict=True):
            out[token] = poses
    return out
