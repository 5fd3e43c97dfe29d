"""What every training task shares: logging an objective's terms and the one optimiser builder."""

from __future__ import annotations

import lightning as L

from walt.models.objectives import Terms
from walt.models.optim import OptimConfig, configure_optimizer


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

    def configure_optimizers(self):
        return configure_optimizer(self, OptimConfig(**self.hparams.optim), self.trainer.estimated_stepping_batches)
