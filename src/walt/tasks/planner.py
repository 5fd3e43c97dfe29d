"""Stage 2's LightningModules: ``PlannerTask`` is the shared machinery; ``planner.task`` (set by the planner's
objective, ``conf/planner/objective/``) names the class: ``LatentPlanner`` (raw, ae, jepa, walt, blind) or
``REPATrajPlanner`` (repa)."""

from __future__ import annotations

import warnings

import numpy as np
import torch
from hydra.utils import instantiate
from tqdm.auto import tqdm

from walt.models.flow import RectifiedFlow
from walt.models.objectives import PlannerObjective
from walt.models.targets import TrajectoryTarget
from walt.models.tokenizer import TrajectoryTokenizer, build_tokenizer, load_tokenizer
from walt.tasks.base import TrainingTask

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


class PlannerTask(TrainingTask):
    """Stage 2: rectified flow on the planner target (``raw`` waypoints or a frozen tokenizer's
    ``latent``), with REPA-Traj given ``repa`` (``walt.models.repa.REPAConfig``). ``model``: the network's
    spec (``_target_`` and arguments); ``tokenizer``: the frozen Stage 1 tokenizer's spec (the latent
    target's, or REPA-Traj's teacher); ``optim``: ``OptimConfig``."""

    networks = ("net",)
    uses_repa = False  # whether this task's objective has the REPA-Traj term

    def __init__(
        self,
        target: str,
        model: dict,
        flow: dict,
        optim: dict,
        seed: int,
        tokenizer: dict | None = None,
        repa: dict | None = None,
    ):
        super().__init__()
        self.save_hyperparameters()
        if (repa is not None) != self.uses_repa:
            raise ValueError(f"{type(self).__name__} {'needs' if self.uses_repa else 'takes no'} REPA-Traj settings")
        if target == "latent" and tokenizer is None:
            raise ValueError("a latent planner needs its Stage 1 tokenizer's config")
        stage1 = build_tokenizer(tokenizer) if target == "latent" else None
        self.target = TrajectoryTarget(target, stage1)
        n, c = self.target.shape
        self.net = instantiate(model, num_tokens=n, in_channels=c)
        self.flow = RectifiedFlow(seed, flow["steps"])
        self.sample_seed = int(flow["sample_seed"])
        self.objective = PlannerObjective(self.flow, (n, self.net.cfg.hidden), repa, tokenizer)

    @classmethod
    def config_problems(cls, cfg) -> list[str]:
        """What this task needs of the composed config (checked at start-up, ``walt.stages.preflight``)."""
        from omegaconf import OmegaConf

        found = []
        if OmegaConf.select(cfg, "planner.target") == "latent" and OmegaConf.select(cfg, "tokenizer.objective") is None:
            found.append("planner.target=latent needs a Stage 1 tokenizer: an experiment with one (ae, jepa, walt)")
        if (OmegaConf.select(cfg, "planner.repa", default=None) is not None) != cls.uses_repa:
            found.append(
                f"planner.task={cls.__name__} {'needs' if cls.uses_repa else 'takes no'} planner.repa: choose "
                "REPA-Traj with planner/objective=repa (experiment=repa), which sets both"
            )
        return found

    # ------------------------------------------------------------------ Stage 1

    def frozen_tokenizers(self) -> list[TrajectoryTokenizer]:
        return [t for t in (self.target.tokenizer, self.objective.teacher) if t is not None]

    def load_stage1(self, path) -> None:
        """Load the frozen Stage 1 tokenizer's weights (its config came with the hyperparameters)."""
        (tok,) = self.frozen_tokenizers()
        tok.load_state_dict(load_tokenizer(path).state_dict())

    def setup(self, stage: str) -> None:
        dm = getattr(self.trainer, "datamodule", None)
        if stage == "fit" and dm is not None:  # standardisation from the train split only
            train = torch.from_numpy(dm.dataset("train").index.arrays["trajectory"]).to(self.device)
            self.target.fit(train)

    # ------------------------------------------------------------------ sampling

    def condition(self, batch) -> torch.Tensor:
        return self.net.encode_condition(batch["wm_tokens"].float(), batch["ego_status"])

    @torch.no_grad()
    def sample(
        self, batch, steps: int | None = None, sample_seed: int | None = None, noise: str = "scene"
    ) -> torch.Tensor:
        """Sampled standardised targets (B, tokens, channels); the noise is keyed by (sample seed, scene),
        or by (sample seed, log) with ``noise="log"`` (``walt.models.flow.PLAN_NOISE``)."""
        seed = self.sample_seed if sample_seed is None else sample_seed
        index = batch["log_idx"] if noise == "log" else batch["scene_idx"]
        z0 = self.flow.plan_noise(seed, index, self.target.shape, noise).to(self.device)
        cond = self.condition(batch)
        return self.flow.sample(lambda z, t: self.net(z, t, cond=cond), z0, steps)

    @torch.no_grad()
    def plan(
        self, batch, steps: int | None = None, sample_seed: int | None = None, noise: str = "scene"
    ) -> torch.Tensor:
        """Sampled plans (B, 8, 3) in metres and radians (latents decoded by the frozen tokenizer)."""
        return self.target.decode(self.sample(batch, steps, sample_seed, noise))

    # ------------------------------------------------------------------ steps

    def training_step(self, batch, batch_idx):
        terms = self.objective(self.net, self.target, batch, self.current_epoch)
        self.log_terms("train", terms, len(batch["trajectory"]))
        return terms.total

    def validation_step(self, batch, batch_idx):
        n = len(batch["trajectory"])
        # the flow loss with draws fixed across epochs (epoch key 0), so its curve is comparable
        self.log(
            "val/flow", self.objective(self.net, self.target, batch, 0).losses["flow"], sync_dist=True, batch_size=n
        )
        for name, value in open_loop_errors(self.plan(batch), batch["trajectory"]).items():
            self.log(f"val/{name}", value, sync_dist=True, prog_bar=name == "ade", batch_size=n)

    def predict_step(self, batch, batch_idx):
        return {"scene_token": list(batch["scene_token"]), "poses": self.plan(batch).float().cpu()}

    # ------------------------------------------------------------------ test: the PDM score

    def attach_scorer(self, scorer) -> None:
        """Score ``trainer.test`` batches with a ``walt.eval.split.BatchScorer`` (PDMS and EPDMS per scene,
        de-duplicated across DDP ranks by ``scene_idx``); it is not part of the checkpoint."""
        from walt.eval.pdm_metric import PDMScore

        self.scorer = scorer
        self.pdm = PDMScore()

    def test_step(self, batch, batch_idx):
        if getattr(self, "scorer", None) is None:
            raise RuntimeError("trainer.test scores plans with the PDM score: call task.attach_scorer(...) first")
        plans = self.plan(batch)
        rows, states = self.scorer(list(batch["scene_token"]), plans.double().cpu().numpy())
        self.pdm.update(batch["scene_idx"], rows, states)
        for name, value in open_loop_errors(plans, batch["trajectory"]).items():
            self.log(f"test/{name}", value, sync_dist=True, batch_size=len(plans))

    def on_test_epoch_end(self) -> None:
        for name, value in self.pdm.compute().items():  # already gathered over the ranks
            self.log(f"test/{name}", value.float(), rank_zero_only=True)
        self.pdm.reset()


class LatentPlanner(PlannerTask):
    """Stage 2 of raw, ae, jepa, walt and blind: the flow loss on raw waypoints or a tokenizer's latents."""


class REPATrajPlanner(PlannerTask):
    """Stage 2 of repa: the raw planner's flow loss plus REPA-Traj, its trajectory stream aligned with the
    frozen JEPA-Traj tokenizer's z_sem (the jepa experiment's, same seed)."""

    uses_repa = True

    @classmethod
    def config_problems(cls, cfg) -> list[str]:
        from hydra.utils import get_class
        from omegaconf import OmegaConf

        from walt.tasks.tokenizer import JEPATrajPretraining

        if found := super().config_problems(cfg):
            return found
        target, task = OmegaConf.select(cfg, "planner.target"), OmegaConf.select(cfg, "tokenizer.task")
        jepa = task is not None and issubclass(get_class(str(task)), JEPATrajPretraining)
        if target == "raw" and jepa:
            return []
        return [
            "REPA-Traj (planner.objective=repa) aligns a raw-target planner with the JEPA-Traj tokenizer; got "
            f"planner.target={target!r}, tokenizer.objective={OmegaConf.select(cfg, 'tokenizer.objective')!r} "
            "(use experiment=repa)"
        ]


@torch.no_grad()
def plan_split(
    task: PlannerTask, dataset, batch_size: int = 256, progress: bool = True, noise: str = "scene"
) -> dict[str, np.ndarray]:
    """``{scene token: (8, 3) float32 poses}`` for every scene of a ``SceneDataset``, one process; ``noise``
    keys each plan's starting noise by scene or by log (``walt.models.flow.PLAN_NOISE``)."""
    task.eval()
    device = task.device
    out: dict[str, np.ndarray] = {}
    starts = range(0, len(dataset), batch_size)
    for start in tqdm(starts, desc=f"planning {dataset.split}", unit="batch", disable=not progress):
        batch = dataset.__getitems__(list(range(start, min(start + batch_size, len(dataset)))))
        batch = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
        for token, poses in zip(batch["scene_token"], task.plan(batch, noise=noise).float().cpu().numpy(), strict=True):
            out[token] = poses
    return out
