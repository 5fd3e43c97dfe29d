"""``ckpt_path=``: a Stage 2 planner checkpoint given on the command line, as lightning-hydra-template's
``ckpt_path``. A planner checkpoint holds everything it plans with (its network, its frozen Stage 1
tokenizer, their configs), so it needs no entry of the stage store:

- a run that only plans or scores (``stage=plan``, ``stage=eval``, ``walt-eval``) plans with it instead
  of the experiment's planner entry; its plans and scores are keyed by the file's sha256;
- a run that trains the planner (``stage=planner``, ``stage=all``) fine-tunes it: the planner starts
  from the checkpoint's weights (all but the frozen tokenizer, which is the experiment's Stage 1 entry)
  with a fresh optimiser, into an entry whose key holds the file's sha256.

Results name the checkpoint (``results.json``: ``checkpoint``).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from walt.utils.config import ConfigError

USES = ("plan", "eval")  # stages that plan with the given checkpoint
TRAINS = ("all", "planner")  # stages whose planner starts from it


def given_checkpoint(cfg: DictConfig) -> Path | None:
    """The file ``ckpt_path`` names (checked to exist), or ``None``."""
    value = OmegaConf.select(cfg, "ckpt_path", default=None)
    if not value:
        return None
    path = Path(str(value)).expanduser().resolve()
    if not path.is_file():
        raise ConfigError(
            f"ckpt_path={value}: no such file (a planner checkpoint, e.g. <planner entry>/checkpoints/last.ckpt)"
        )
    return path


def plans_with_checkpoint(cfg: DictConfig) -> bool:
    """Whether this run plans with the given checkpoint rather than a planner entry of the store."""
    return given_checkpoint(cfg) is not None and str(cfg.stage) in USES


def fine_tunes(cfg: DictConfig) -> bool:
    """Whether this run's planner starts from the given checkpoint."""
    return given_checkpoint(cfg) is not None and str(cfg.stage) in TRAINS


@cache
def _sha256(path: Path, size: int, mtime_ns: int) -> str:
    from walt.data.token_store import sha256_file

    return sha256_file(path)


def checkpoint_sha256(path: Path) -> str:
    stat = path.stat()
    return _sha256(path, stat.st_size, stat.st_mtime_ns)


def checkpoint_record(cfg: DictConfig) -> dict | None:
    """What ``results.json`` says of the given checkpoint: its file, its sha256, and what the run did with it."""
    path = given_checkpoint(cfg)
    if path is None:
        return None
    use = "planner" if plans_with_checkpoint(cfg) else "fine-tuned from" if fine_tunes(cfg) else "unused"
    return {"path": str(path), "sha256": checkpoint_sha256(path), "use": use}


def load_planner(path: Path):
    """The planner task a checkpoint holds (a named error if it holds another task or none)."""
    from walt.tasks.base import load_task
    from walt.tasks.planner import LatentPlanner

    try:
        task = load_task(path, map_location="cpu")
    except (ValueError, KeyError, RuntimeError, OSError) as err:
        raise ConfigError(f"ckpt_path={path}: not a walt checkpoint ({type(err).__name__}: {err})") from err
    if not isinstance(task, LatentPlanner):
        raise ConfigError(f"ckpt_path={path}: a {type(task).__name__} checkpoint, not a Stage 2 planner's")
    return task


def initialise_from(task, path: Path) -> None:
    """Load the planner weights of checkpoint ``path`` into ``task`` (not its frozen Stage 1 tokenizer, which
    the task already has from its own entry); a checkpoint of another shape is named, with the first
    parameter that differs."""
    source = load_planner(path).state_dict()
    own = task.state_dict()
    keep = {k: v for k, v in source.items() if not k.startswith("target.")}
    wanted = {k for k in own if not k.startswith("target.")}
    if set(keep) != wanted:
        differ = sorted(set(keep) ^ wanted)[0]
        raise ConfigError(
            f"ckpt_path={path}: its planner has other parameters than this run's ({differ}); fine-tune "
            "with the planner settings it was trained with"
        )
    for name, value in keep.items():
        if own[name].shape != value.shape:
            raise ConfigError(
                f"ckpt_path={path}: {name} is {tuple(value.shape)} there and {tuple(own[name].shape)} here; fine-tune "
                "with the planner settings it was trained with"
            )
    task.load_state_dict(keep, strict=False)
