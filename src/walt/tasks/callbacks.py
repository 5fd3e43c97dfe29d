"""Lightning callbacks shared by the training tasks."""

from __future__ import annotations

import atexit

import torch
from lightning.pytorch import Callback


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
