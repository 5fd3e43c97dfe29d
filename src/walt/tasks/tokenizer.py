"""Stage 1's LightningModules: the trajectory tokenizer trained with its ``TokenizerObjective``.

``TokenizerTask`` is the shared machinery; the objective's YAML (``conf/tokenizer/objective/``) names the
class that trains it (``tokenizer.task``): ``TokenizerPretraining`` (ae, walt) or ``JEPATrajPretraining``
(jepa, and repa's teacher)."""

from __future__ import annotations

import math

import torch
from hydra.utils import instantiate

from walt.models.jepa import JEPATrajTerm
from walt.models.kinematics import kinematic_errors
from walt.models.objectives import TokenizerObjective
from walt.models.terms import LossTerm, TermContext
from walt.tasks.base import TrainingTask


def trajectory_errors(pred: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
    """ADE and FDE (m) over the waypoints' (x, y), heading error (deg): (B, P, 3) each -> scalars."""
    dist = (pred[..., :2] - target[..., :2]).norm(dim=-1)  # (B, P)
    dh = torch.atan2(torch.sin(pred[..., 2] - target[..., 2]), torch.cos(pred[..., 2] - target[..., 2]))
    return {"ade": dist.mean(), "fde": dist[:, -1].mean(), "heading_deg": dh.abs().mean() * 180.0 / math.pi}


def build_term(spec: dict, context: TermContext) -> LossTerm:
    """A loss-term plug-in from its spec (``_target_`` and settings)."""
    from hydra.utils import get_class

    settings = dict(spec)
    return get_class(settings.pop("_target_"))(context, **settings)


class TokenizerTask(TrainingTask):
    """Stage 1. ``model``: the tokenizer network's spec (``_target_`` and config); ``terms``: the objective's
    loss-term specs by name (``walt.models.terms``); ``reconstruction``: ``lambda_rec``, ``rec_loss``,
    ``lambda_kinematics``; ``optim``: ``OptimConfig``; ``teacher_shape``: (M, d_w) of the world model's
    tokens, for terms that read them; ``global_batch``: the batch over all ranks."""

    networks = ("tokenizer",)
    required_term: type[LossTerm] | None = None  # a term the objective of this task must have

    def __init__(
        self,
        model: dict,
        terms: dict,
        reconstruction: dict,
        optim: dict,
        seed: int,
        global_batch: int,
        teacher_shape: tuple[int, int] | None = None,
    ):
        super().__init__()
        self.save_hyperparameters()
        self.tokenizer = instantiate(model)
        shape = tuple(int(v) for v in teacher_shape) if teacher_shape is not None else None
        context = TermContext(self.tokenizer.cfg, int(seed), int(global_batch), shape)
        built = {name: build_term(spec, context) for name, spec in terms.items()}
        if self.required_term is not None and not any(isinstance(t, self.required_term) for t in built.values()):
            raise ValueError(f"{type(self).__name__} trains an objective with a {self.required_term.__name__}")
        self.objective = TokenizerObjective(self.tokenizer.cfg.p_sem, int(seed), built, **reconstruction)

    @classmethod
    def config_problems(cls, cfg) -> list[str]:
        """What this task needs of the composed config (checked at start-up, ``walt.stages.preflight``)."""
        from walt.stages.tokenizer import term_classes

        if cls.required_term is not None and not any(issubclass(c, cls.required_term) for c in term_classes(cfg)):
            return [
                f"tokenizer.task={cls.__name__} trains an objective with a {cls.required_term.__name__} term: choose "
                "the objective that has one (tokenizer/objective=jepa), which sets both"
            ]
        return []

    def setup(self, stage: str) -> None:
        if stage == "fit":
            self.fit_statistics()

    def configure_model(self) -> None:
        # Lightning's weight averaging copies the module when fitting starts, after this hook and before
        # ``setup``: the copy must hold the train statistics already
        self.fit_statistics()

    def fit_statistics(self) -> None:
        """Normalisation (and the terms' statistics) from the train split only; the same on every call."""
        dm = getattr(self._trainer, "datamodule", None) if self._trainer is not None else None
        if dm is None or "train" not in getattr(dm, "datasets", {}):
            return
        train = dm.dataset("train")
        self.tokenizer.set_normalization(torch.from_numpy(train.index.arrays["trajectory"]).to(self.device))
        self.objective.setup(train)

    def training_step(self, batch, batch_idx):
        terms, _ = self.objective(self.tokenizer, batch, self.current_epoch, self.global_step)
        self.log_terms("train", terms, len(batch["trajectory"]))
        return terms.total

    def validation_step(self, batch, batch_idx):
        terms, out = self.objective.validate(self.tokenizer, batch)
        n = len(batch["trajectory"])
        recon = self.tokenizer.denormalize(out["recon_n"])
        errors = trajectory_errors(recon, batch["trajectory"])
        errors |= {f"kin_{k}": v for k, v in kinematic_errors(recon, batch["trajectory"]).items()}  # EC's signals
        for name, value in {**terms.losses, **errors}.items():
            self.log(f"val/{name}", value, sync_dist=True, prog_bar=name == "ade", batch_size=n)
        for name, value in terms.stats.items():
            self.log(f"val/{name}", value, batch_size=n)

    def optimizer_step(self, *args, **kwargs) -> None:
        super().optimizer_step(*args, **kwargs)
        # part of the step, not of a batch-end hook: a checkpoint taken after any batch holds it
        self.objective.after_step()


class TokenizerPretraining(TokenizerTask):
    """Stage 1 of ae (L_rec alone) and walt (L_rec + lambda_align L_WALT): the dual-branch tokenizer."""


class JEPATrajPretraining(TokenizerTask):
    """Stage 1 of jepa, whose tokenizer is also repa's teacher: L_rec + JEPA-Traj with SIGReg."""

    required_term = JEPATrajTerm
