"""Lightning callbacks shared by the training tasks."""

from __future__ import annotations

import atexit
import logging
import os
import signal
from pathlib import Path

import torch
from lightning.pytorch import Callback
from lightning.pytorch.callbacks import BasePredictionWriter

from walt.utils.io import atomic_write_pickle

log = logging.getLogger(__name__)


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


class ResumeCheckpoint(Callback):
    """Write ``last.ckpt`` after every training epoch (after its validation) and, with
    ``every_n_steps``, after every N-th training step inside an epoch; atomically: to a temporary name,
    then renamed over the previous one, which is kept as ``previous.ckpt``. A stage killed at any moment
    resumes from the last checkpoint (``resume_from``), with the training loader's position in it
    (``walt.data.sampler.ResumableLoader``); a checkpoint Lightning saves only when training ends
    (``ModelCheckpoint(save_top_k=0, save_last=True)``) would lose every epoch.

    ``warning``: the signal by which the job's launcher warns of a time limit or a preemption
    (``preemption_signal``). Its handler is set aside while the stage trains: the warning is noted,
    ``last.ckpt`` written after the step in progress (all DDP ranks agree on which), and the launcher's
    handler run then, which requeues the job; a warning in the fit's last step is honoured when the fit
    ends. The requeued job resumes from that checkpoint to the weights of an uninterrupted run."""

    def __init__(self, path: str | os.PathLike, every_n_steps: int = 0, warning: signal.Signals | None = None):
        self.path = Path(path)
        self.previous = self.path.with_name(PREVIOUS)
        self.every_n_steps = int(every_n_steps)
        self.warning, self.warned, self._launcher_handler = warning, False, None

    def on_fit_start(self, trainer, pl_module) -> None:
        if self.warning is not None:
            self._launcher_handler = signal.signal(self.warning, self._note_warning)

    def _note_warning(self, signum, frame) -> None:
        log.warning("%s: writing last.ckpt after this step, then the job is requeued", signal.Signals(signum).name)
        self.warned = True

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        # not after an epoch's last batch: its validation and the end-of-epoch checkpoint follow
        stepped = (batch_idx + 1) % trainer.accumulate_grad_batches == 0  # not inside an accumulation
        if not stepped or batch_idx + 1 >= trainer.num_training_batches:
            return
        warned = self._agreed_warning(trainer)
        if warned or (self.every_n_steps and trainer.global_step % self.every_n_steps == 0):
            self._save(trainer)
        if warned:
            self._hand_over()

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        self._save(trainer)  # a warning now waits for the next step: the epoch's best checkpoint comes after

    def on_fit_end(self, trainer, pl_module) -> None:
        if self.warning is not None and self._agreed_warning(trainer):
            self._hand_over()  # last.ckpt holds the last epoch: the requeued job finalises the entry
        self._restore()

    def on_exception(self, trainer, pl_module, exception) -> None:
        self._restore()

    def _agreed_warning(self, trainer) -> bool:
        if self.warning is None:
            return False
        if trainer.world_size == 1:
            return self.warned
        return bool(trainer.strategy.reduce_boolean_decision(self.warned, all=False))  # warned on any rank

    def _restore(self) -> None:
        if self._launcher_handler is not None:
            signal.signal(self.warning, self._launcher_handler)
            self._launcher_handler = None

    def _hand_over(self) -> None:
        """Run the launcher's handler (submitit's requeues the job and exits); a rank it leaves running
        (a DDP rank other than 0: rank 0 requeues the whole job) exits here."""
        handler = self._launcher_handler
        self._restore()
        if callable(handler):
            handler(self.warning, None)
        raise SystemExit(f"{signal.Signals(self.warning).name}: last.ckpt written; the requeued job resumes from it")

    def _save(self, trainer) -> None:
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        trainer.save_checkpoint(tmp)  # every rank takes part; rank 0 writes
        if trainer.is_global_zero:
            if self.path.exists():
                os.replace(self.path, self.previous)
            os.replace(tmp, self.path)
        trainer.strategy.barrier("walt_resume_checkpoint")


def preemption_signal() -> signal.Signals | None:
    """The signal by which this process's launcher warns of the job's time limit or its preemption, where
    the launcher handles one: a submitit job's (``SUBMITIT_PREEMPT_SIGNAL``, USR2 unless set; on SLURM
    sent ``signal_delay_s`` before the time limit, and on preemption), whose handler requeues the job.
    ``None`` outside such a job."""
    if "SUBMITIT_FOLDER" not in os.environ:  # set by submitit's job runner
        return None
    warning = getattr(signal, "SIG" + os.environ.get("SUBMITIT_PREEMPT_SIGNAL", "USR2"), None)
    return warning if warning is not None and callable(signal.getsignal(warning)) else None


PREVIOUS = "previous.ckpt"


class NonFiniteError(ValueError):
    """Training or its metrics went non-finite: the message names the task, the batch and its scenes."""


class StopOnNonFinite(Callback):
    """Stop at the first non-finite training loss, naming the epoch, the batch and its first scenes
    (nothing after it is trained, and the stage's entry is not finalised)."""

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        loss = outputs.get("loss") if isinstance(outputs, dict) else outputs
        if loss is None or bool(torch.isfinite(loss.detach()).all()):
            return
        scenes = list(batch.get("scene_token", []))[:3] if isinstance(batch, dict) else []
        where = f", scenes {', '.join(scenes)}" if scenes else ""
        raise NonFiniteError(
            f"{type(pl_module).__name__}: the training loss is {float(loss.detach().float().mean())} at epoch "
            f"{trainer.current_epoch}, batch {batch_idx}{where}; if it reads world-model tokens, check them "
            "(walt-cache verify <token store>; walt-cache --force with this run's options encodes them again)"
        )


def resume_from(path: str | os.PathLike) -> Path | None:
    """The checkpoint to resume from: ``last.ckpt`` or, if it cannot be read, the ``previous.ckpt``
    before it (an unreadable file is moved aside to ``<name>.unreadable``, with a warning naming it);
    ``None`` when there is none (the stage starts from scratch)."""
    path = Path(path)
    for candidate in (path, path.with_name(PREVIOUS)):
        if not candidate.is_file():
            continue
        try:
            torch.load(candidate, map_location="cpu", weights_only=False, mmap=True)
            return candidate
        except Exception as err:  # a truncated or damaged file: torch names no path, so say which
            aside = candidate.with_name(candidate.name + ".unreadable")
            os.replace(candidate, aside)
            log.warning("%s cannot be read (%s: %s); moved aside to %s", candidate, type(err).__name__, err, aside)
    return None


class PlanWriter(BasePredictionWriter):
    """Write ``trainer.predict``'s plans as one ``{scene token: (8, 3) float32 poses}`` pickle.

    Works with any planner whose ``predict_step`` returns ``{"scene_token": [...], "poses": (B, 8, 3)}``.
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
            plans.update(zip(out["scene_token"], poses, strict=True))
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            parts = [None] * torch.distributed.get_world_size()
            torch.distributed.all_gather_object(parts, plans)
            plans = {k: v for part in parts for k, v in part.items()}
        if trainer.is_global_zero:
            atomic_write_pickle(self.path, plans)


class PlanFigures(Callback):
    """Draws a few validation scenes' sampled plans against the ground truth into TensorBoard after
    each validation epoch (never during Lightning's sanity check), a small version of walt-analyze's."""

    def __init__(self, scenes: int = 4):
        self.scenes = scenes
        self._batch = None

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        if batch_idx == 0 and not trainer.sanity_checking:
            n = self.scenes
            self._batch = {k: (v[:n] if hasattr(v, "__getitem__") else v) for k, v in batch.items()}

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        batch, self._batch = self._batch, None
        writer = getattr(trainer.logger, "experiment", None)
        if trainer.sanity_checking or batch is None or not trainer.is_global_zero or not hasattr(writer, "add_figure"):
            return
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        plans = pl_module.plan(batch).float().cpu().numpy()
        truth = batch["trajectory"].float().cpu().numpy()
        fig, axes = plt.subplots(1, len(plans), figsize=(2.2 * len(plans), 2.6), squeeze=False)
        for ax, p, t in zip(axes[0], plans, truth, strict=True):
            ax.plot(-t[:, 1], t[:, 0], "-o", color="limegreen", ms=2, label="ground truth")
            ax.plot(-p[:, 1], p[:, 0], "-o", color="red", ms=2, label="plan")
            ax.set_aspect("equal", adjustable="datalim")
            ax.tick_params(labelsize=6)
        axes[0, 0].legend(fontsize=6)
        fig.tight_layout()
        writer.add_figure("val/plans", fig, global_step=trainer.global_step)
        plt.close(fig)
