"""What every training task shares: logging an objective's terms and the one optimiser builder."""

from __future__ import annotations

import lightning as L

from walt.models.objectives import Terms
from walt.models.optim import OptimConfig, configure_optimizer

TASK_CLASS = "walt_task_class"  # the checkpoint key naming the task's class (``load_task``)


def load_task(path, **kwargs) -> L.LightningModule:
    """The task a walt checkpoint holds, as the class that saved it (``LatentPlanner``, ``REPATrajPlanner``,
    ``TokenizerPretraining``, ...): ``load_from_checkpoint`` of that class."""
    import torch
    from hydra.utils import get_class

    target = torch.load(path, map_location="cpu", weights_only=False, mmap=True).get(TASK_CLASS)
    if target is None:
        raise ValueError(
            f"{path}: this checkpoint names no task class ({TASK_CLASS}): it was written by an earlier walt, whose "
            "stage keys differ from this one's; the same command retrains it into a new entry"
        )
    return get_class(target).load_from_checkpoint(path, **kwargs)


class TrainingTask(L.LightningModule):
    """A LightningModule whose ``hparams.optim`` holds an :class:`~walt.models.optim.OptimConfig`;
    ``networks`` names its trained network attributes (what ``<stage>.compile`` compiles)."""

    networks: tuple[str, ...] = ()

    def compile_networks(self) -> None:
        """``torch.compile`` each network in place (``nn.Module.compile``: its state-dict keys and so
        its checkpoints stay those of the eager module); compiled on the first step."""
        for name in self.networks:
            getattr(self, name).compile()

    def log_terms(self, prefix: str, terms: Terms, batch_size: int) -> None:
        """Loss terms and the total as global-batch means under DDP; stats as this rank computed them
        (they are already global: retrieval accuracy over the gathered batch, alpha)."""
        for name, value in {**terms.losses, "loss": terms.total}.items():
            self.log(f"{prefix}/{name}", value, sync_dist=True, batch_size=batch_size, prog_bar=name == "loss")
        for name, value in terms.stats.items():
            self.log(f"{prefix}/{name}", value, batch_size=batch_size)

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint[TASK_CLASS] = f"{type(self).__module__}.{type(self).__qualname__}"

    def configure_optimizers(self):
        return configure_optimizer(self, OptimConfig(**self.hparams.optim), total_steps(self.trainer))


def total_steps(trainer) -> int:
    """The optimiser steps of the whole fit, for the learning-rate schedule: the data module's training
    batches per epoch (``train_batches()``) times the epochs. Lightning's ``estimated_stepping_batches``
    would load the train loader before a resumed run's loop state is restored, and that loader would
    then never get its checkpointed position (``walt.data.sampler.ResumableLoader``)."""
    batches = getattr(trainer.datamodule, "train_batches", None)
    plain = trainer.max_steps == -1 and trainer.limit_train_batches == 1.0 and trainer.accumulate_grad_batches == 1
    if batches is None or not plain:
        if not plain:
            import logging

            logging.getLogger(__name__).warning(
                "trainer.max_steps, limit_train_batches or accumulate_grad_batches is set: the schedule's length "
                "is Lightning's estimate, and a run resumed inside an epoch restarts that epoch's batches"
            )
        return trainer.estimated_stepping_batches
    return int(batches()) * int(trainer.max_epochs)
