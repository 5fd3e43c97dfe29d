"""Lightning callbacks shared by the training tasks."""

from __future__ import annotations

import atexit
import os
from pathlib import Path

import torch
from lightning.pytorch import Callback
from lightning.pytorch.callbacks import BasePredictionWriter

from walt.utils.io import atomic_write_pickle


def _destroy_process_group() -> None:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()


class DestroyProcessGroupAtExit(Callback):
    """Destroy the process group when a DDP worker exits.

    Lightning does so only for NCCL; a gloo group left to the interpreter's shutdown can abort
    the worker ("terminate called without an active exception") after a finished fit, which a
    spawned run then reports as a failure.
    """

    def setup(self, trainer, pl_module, stage: str) -> None:
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            atexit.register(_destroy_process_group)


class PlanWriter(BasePredictionWriter):
    """Write ``trainer.predict``'s plans as one ``{scene token: (8, 3) float32 poses}`` pickle.

    Works with any planner whose ``predict_step`` returns ``{"token": [...], "poses": (B, 8, 3)}``.
    Under DDP every rank's plans are gathered to rank 0, which writes the file atomically; the
    scenes a distributed sampler repeats to even out the ranks collapse onto their token.
    """

    def __init__(self, path: str | os.PathLike):
        super().__init__(write_interval="epoch")
        self.path = Path(path)

    def write_on_epoch_end(self, trainer, pl_module, predictions, batch_indices) -> None:
        plans = {}
        for out in predictions:
            poses = out["poses"].float().cpu().numpy()
            plans.update(zip(out["token"], poses, strict=True))
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            parts = [None] * torch.distributed.get_world_size()
            torch.distributed.all_gather_object(parts, plans)
            plans = {k: v for part in parts for k, v in part.items()}
        if trainer.is_global_zero:
            atomic_write_pickle(self.path, plans)
