"""The one shape of a training stage: fit a task inside its stage-store entry.

``fit_in_entry`` owns everything the world model, Stage 1 and Stage 2 share: seeding before the
task is built, the checkpoint callback in the entry's ``checkpoints/`` and the configured
callbacks (``conf/callbacks/``) and logger (``conf/logger/``, TensorBoard by default), resuming
from ``last.ckpt`` after an interruption, the DDP rank rule (only global rank 0 reloads, writes and
finalises), reloading the final (or best) checkpoint and writing ``metrics.json``. A stage says
only what differs: how to make its data and task (``make_task``), what to monitor and what to save.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from walt.stages.store import (
    BEST_CHECKPOINT,
    CHECKPOINTS,
    LAST_CHECKPOINT,
    LOGS,
    METRICS,
    StageEntry,
    secondary_rank,
)
from walt.utils.config import ConfigError
from walt.utils.io import atomic_write_json

log = logging.getLogger(__name__)


@dataclass
class Fitted:
    """A finished fit on global rank 0: the trainer, the data, and the task reloaded from the
    checkpoint the stage keeps (the last epoch, or the best under ``monitor``)."""

    trainer: Any
    datamodule: Any
    task: Any
    seconds: float
    work: Path
    debug: dict | None = None  # the debug preset it trained under (conf/debug/), recorded in metrics.json


MakeTask = Callable[[], tuple[Any, Any]]  # () -> (datamodule, task), called after seeding


def callbacks(cfg: DictConfig, work: Path, monitor: str | None) -> list:
    """The stage's callbacks: ``ResumeCheckpoint`` (``work/checkpoints/last.ckpt`` after every epoch and
    every ``checkpoint_every_n_steps``, and when the job's launcher warns of its time limit: what an
    interrupted or requeued stage resumes from), then the configured
    ones; ``model_checkpoint`` keeps the best epoch by ``monitor`` where the stage selects one
    (``best.ckpt``) and is left out otherwise."""
    from walt.tasks.callbacks import ResumeCheckpoint, StopOnNonFinite, preemption_signal

    every = int(OmegaConf.select(cfg, "checkpoint_every_n_steps", default=0) or 0)
    resume = ResumeCheckpoint(work / CHECKPOINTS / f"{LAST_CHECKPOINT}.ckpt", every, preemption_signal())
    out = [StopOnNonFinite(), resume]
    for name, spec in (OmegaConf.select(cfg, "callbacks") or {}).items():
        if spec is None:
            continue
        if name == "model_checkpoint":
            if monitor:
                select = {"monitor": monitor, "mode": "min", "save_top_k": 1, "filename": BEST_CHECKPOINT}
                out.append(instantiate(spec, dirpath=str(work / CHECKPOINTS), save_last=False, **select))
        else:
            out.append(instantiate(spec))
    if monitor and not any(type(c).__name__ == "ModelCheckpoint" for c in out):
        raise ConfigError(f"callbacks.model_checkpoint is required: this stage keeps its best epoch by {monitor}")
    return out


def fit_in_entry(
    cfg: DictConfig,
    work: Path,
    *,
    name: str,
    seed: int,
    train: DictConfig | dict,
    make_task: MakeTask,
    monitor: str | None = None,
    extra_callbacks: tuple = (),
    compile: bool = False,
) -> Fitted | None:
    """Fit the task ``make_task`` returns for ``train.epochs`` epochs (validating every ``train.val_every``),
    resuming from ``work/checkpoints/last.ckpt``; ``None`` on DDP ranks other than 0. ``compile``:
    train its networks under ``torch.compile`` (not part of a stage's key: compiled and eager steps
    compute the same function, differing only in float rounding, as the reduction order across DDP
    ranks does)."""
    import lightning as L

    from walt.tasks.callbacks import DestroyProcessGroupAtExit, resume_from

    L.seed_everything(int(seed), workers=True)
    datamodule, task = make_task()
    validates = datamodule.has_split("val")  # real logs may come without a val split (navtrain alone)
    if monitor and not validates:
        raise ConfigError(f"{name} selects its checkpoint on the val split: configure data.splits.val")
    if compile:
        task.compile_networks()
    logger_cfg = OmegaConf.select(cfg, "logger")
    logger = instantiate(logger_cfg, **{run_name_argument(logger_cfg): name}) if logger_cfg else False
    stage_callbacks = callbacks(cfg, work, monitor)
    debug = OmegaConf.select(cfg, "debug.trainer", default=None)  # conf/debug/: keyed (training_reads)
    trainer = instantiate(
        cfg.trainer,
        **(OmegaConf.to_container(debug, resolve=True) if debug else {}),
        enable_checkpointing=monitor is not None,  # no checkpoint of Lightning's own beside last.ckpt
        max_epochs=int(train["epochs"]),
        check_val_every_n_epoch=int(train.get("val_every", 1)),
        **({} if validates else {"limit_val_batches": 0}),
        default_root_dir=str(work),
        logger=logger,
        callbacks=[*stage_callbacks, *extra_callbacks, DestroyProcessGroupAtExit()],
    )
    last = work / CHECKPOINTS / f"{LAST_CHECKPOINT}.ckpt"
    resume = resume_from(last) if not secondary_rank() else (last if last.is_file() else None)
    if resume is not None and not secondary_rank():
        log.info("%s resumes from %s (%s)", name, resume, _position(resume))
    started = time.perf_counter()
    trainer.fit(task, datamodule, ckpt_path=str(resume) if resume else None)
    if not trainer.is_global_zero:  # DDP ranks > 0 started by the launcher stop here
        return None
    seconds = time.perf_counter() - started
    record_logs(work, trainer)
    best = trainer.checkpoint_callback.best_model_path if monitor else None  # none after a debug fast_dev_run
    kept = best or (last if last.is_file() else resume)
    final = type(task).load_from_checkpoint(kept, map_location="cpu")
    debug_cfg = OmegaConf.select(cfg, "debug", default=None)
    debug_record = OmegaConf.to_container(debug_cfg, resolve=True) if debug_cfg is not None else None
    return Fitted(trainer, datamodule, final, seconds, work, debug_record)


# what a logger calls the run of one stage, where it is not `version` (TensorBoard's and CSV's sub-folder):
# a wandb run's `version` is its id, which must be unique, while its name need not be
RUN_NAMES = {"WandbLogger": "name", "MLFlowLogger": "run_name"}


def run_name_argument(logger_cfg) -> str:
    """The argument of the configured logger class that names a stage's run (``version`` unless ``RUN_NAMES``)."""
    target = str(OmegaConf.select(logger_cfg, "_target_", default=""))
    return RUN_NAMES.get(target.rsplit(".", 1)[-1], "version")


def _position(checkpoint: Path) -> str:
    """Where a checkpoint stands: its step, and the end of an epoch or the batches of one it has trained."""
    import torch

    state = torch.load(checkpoint, map_location="cpu", weights_only=False, mmap=True)
    loops = state.get("loops", {}).get("fit_loop", {})
    loader = (loops.get("state_dict", {}).get("combined_loader") or [{}])[0]
    done = loops.get("epoch_progress", {}).get("current", {}).get("processed")
    where = f"step {state.get('global_step')}"
    if "batches" not in loader:
        return f"epoch {state.get('epoch')}, {where}"
    if done is not None and done > loader["epoch"]:  # saved after the epoch was processed
        return f"{where}, at the end of epoch {loader['epoch']}"
    return f"{where}, {loader['batches']} batches into epoch {loader['epoch']}"


def non_finite(values: Any, prefix: str = "") -> list[str]:
    """The keys of the non-finite numbers in a (nested) mapping of metrics."""
    if isinstance(values, dict):
        return [k for key, v in values.items() for k in non_finite(v, f"{prefix}{key}/")]
    if isinstance(values, float) and not math.isfinite(values):
        return [f"{prefix.rstrip('/')}={values}"]
    return []


def write_metrics(fitted: Fitted, epochs: int, **stage_metrics) -> dict:
    """``metrics.json``: what every training stage records, and what this one adds. Non-finite metrics
    are an error: such an entry is never marked complete (a rerun trains it again)."""
    from walt.tasks.callbacks import NonFiniteError

    if bad := non_finite(stage_metrics):
        raise NonFiniteError(f"{fitted.work}: non-finite metrics {', '.join(bad[:5])}; the entry is not finalised")
    n_train = len(fitted.datamodule.dataset("train"))
    result = {
        **({"debug": fitted.debug} if fitted.debug is not None else {}),
        "epochs": int(epochs),
        "train_seconds": round(fitted.seconds, 1),
        "train_scenes": n_train,
        "samples_per_second": round(n_train * int(epochs) / fitted.seconds, 1),
        **stage_metrics,
    }
    atomic_write_json(fitted.work / METRICS, result)
    return result


def ensure_built(entry: StageEntry, make: Callable[[Path], object], run_dir: Path | None = None) -> dict:
    """Build ``entry`` with ``make(work)`` unless it is complete (``StageEntry.ensure``); its ``metrics.json``
    (``{}`` on a DDP rank other than 0, which only takes part in the fit). ``run_dir``: this run's folder,
    which gets links to the entry's training curves where another run trained it (``link_logs``)."""
    entry.ensure(make, collective=True)  # every DDP rank fits; rank 0 alone finalises
    if secondary_rank():
        return {}
    if run_dir is not None:
        link_logs(entry, run_dir)
    return entry.metrics()


def record_logs(work: Path, trainer) -> None:
    """Add the folder the fit's logger wrote to (TensorBoard, CSV) to ``work/logs.json``: an entry trained
    over several runs (resumed) has its curves in each of their folders."""
    log_dir = getattr(trainer.logger, "log_dir", None) if trainer.logger else None
    if not log_dir:
        return
    path = work / LOGS
    dirs = json.loads(path.read_text())["log_dirs"] if path.is_file() else []
    atomic_write_json(path, {"log_dirs": [*dirs, str(Path(log_dir).resolve())]})


def link_logs(entry: StageEntry, run_dir: Path) -> list[Path]:
    """Symlink the training curves of ``entry`` into ``run_dir`` (``<run>/<logger dir>/<version>``, as the
    run that trained it has them), where this run reused the entry: ``tensorboard --logdir <sweep>`` then
    shows every run's curves. Returns the links made."""
    path = entry.path / LOGS
    if not path.is_file():
        return []
    made = []
    for k, source in enumerate(json.loads(path.read_text())["log_dirs"]):
        source = Path(source)
        if not source.is_dir() or run_dir.resolve() in source.parents:
            continue  # gone, or this run's own
        # <run that trained it>/<tb>/<version>: the same place under this run
        link = run_dir / source.parent.name / (source.name if k == 0 else f"{source.name}.{k}")
        if link.exists() or link.is_symlink():
            continue
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to(source, target_is_directory=True)
        made.append(link)
    return made
