"""The shape of every ``walt-*`` Hydra command: its config, its one-line errors, and overrides that are closed.

Hydra refuses an override of a key the config does not have, but its message suggests ``+key=value``,
which adds the key and runs with it unused. ``hydra_command`` turns that refusal into one line that names
the key and the nearest key the config has (and the start-up check refuses a ``+``-added key the same
way, ``walt.schema``).
"""

from __future__ import annotations

import contextlib
import difflib
import errno
import os
import re
import sys
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

FULL_ERROR = "HYDRA_FULL_ERROR"
# walt's launcher presets (conf/hydra/launcher/submitit_*.yaml) are merged over the submitit plugin's typed
# configs of the same names: what Hydra 1.3 calls automatic schema matching, and warns about on every run
# (in this process and in each submitit job, which imports this module when it loads its task function)
SCHEMA_MATCHING = r"\s*'hydra/launcher/submitit_(local|slurm)' is validated against ConfigStore schema"
warnings.filterwarnings("ignore", message=SCHEMA_MATCHING, category=UserWarning)


def hydra_command(config_name: str, app: str, body: Callable[[DictConfig], Any]) -> Callable[[], None]:
    """The console entry point of ``app``: compose ``config_name`` (``conf/``) with the command line's
    overrides and run ``body`` on it, a user's error ending in one line on stderr and exit code 2."""
    import hydra

    from walt._conf import config_dir

    user_full_error = os.environ.get(FULL_ERROR)

    @hydra.main(version_base="1.3", config_path=config_dir(), config_name=config_name)
    def task(cfg: DictConfig) -> Any:
        _restore(user_full_error)  # composed: from here on Hydra reports errors as the user asked
        with one_line_errors(app):
            return body(cfg)  # what a sweeper optimises (walt-train: optimized_metric)

    def main() -> None:
        from hydra.errors import ConfigCompositionException

        os.environ[FULL_ERROR] = "1"  # a composition error reaches this function, not Hydra's printer
        try:
            task()
        except ConfigCompositionException as err:
            if user_full_error == "1":
                raise
            key = unknown_key(err)
            if key is None:
                print(f"{app}: error: {_compact(err)}", file=sys.stderr)
                sys.exit(1)
            print(f"{app}: error: {unknown_key_message(key, config_name)}", file=sys.stderr)
            sys.exit(2)
        finally:
            _restore(user_full_error)

    return main


def user_errors() -> tuple[type[BaseException], ...]:
    """Errors whose message says what to change (a config value, a path, a damaged file)."""
    from walt.data.navsim.errors import LogFormatError
    from walt.data.navsim.pickle_io import UnsafePickleError
    from walt.data.token_store import TokenStoreError
    from walt.eval.scene import ScoringError
    from walt.navsim_agent import PlansError
    from walt.tasks.callbacks import NonFiniteError
    from walt.utils.config import ConfigError

    return (
        ConfigError,
        TokenStoreError,
        LogFormatError,
        UnsafePickleError,
        ScoringError,
        PlansError,
        NonFiniteError,
        FileNotFoundError,
    )


@contextlib.contextmanager
def one_line_errors(app: str) -> Iterator[None]:
    """A user's error ends the command with one line on stderr and exit code 2, not a traceback
    (``HYDRA_FULL_ERROR=1`` shows it); anything else is a bug and keeps its traceback."""
    try:
        yield
    except user_errors() as err:
        if os.environ.get(FULL_ERROR) == "1":
            raise
        print(f"{app}: error: {err}", file=sys.stderr)
        sys.exit(2)
    except OSError as err:
        if err.errno != errno.ENOSPC or os.environ.get(FULL_ERROR) == "1":
            raise
        print(f"{app}: error: {disk_full_message(err)}", file=sys.stderr)
        sys.exit(2)


def disk_full_message(err: OSError) -> str:
    """A full disk: the file being written, the entry it belongs to and what it holds so far, the space left."""
    import shutil

    path = Path(err.filename or ".")
    entry = next((p for p in (path, *path.parents) if p.name.endswith(".partial")), path.parent)
    held = sum(f.stat().st_size for f in entry.rglob("*") if f.is_file()) if entry.is_dir() else 0
    where = next((p for p in (entry, *entry.parents) if p.exists()), Path("."))
    free = shutil.disk_usage(where).free
    return (
        f"no space left on the device writing {path}: {free / 1e6:.1f} MB free there, and {entry} holds "
        f"{held / 1e6:.1f} MB so far; free space (or move the store: paths.root= / paths.store=) and rerun "
        "the same command, which resumes from what is written"
    )


def _restore(value: str | None) -> None:
    if value is None:
        os.environ.pop(FULL_ERROR, None)
    else:
        os.environ[FULL_ERROR] = value


def _compact(err: BaseException) -> str:
    text = str(err)
    if err.__cause__ is not None:
        text += f": {str(err.__cause__).splitlines()[0]}"
    return " ".join(text.split()).split(" Config search path:")[0]


def unknown_key(err: BaseException) -> str | None:
    """The key of an override that names no setting, from Hydra's composition error (else ``None``)."""
    from omegaconf.errors import ConfigAttributeError, ConfigKeyError

    if not isinstance(err.__cause__, ConfigKeyError | ConfigAttributeError):
        return None
    match = re.search(r"Could not override '([^']+)'", str(err))
    return match.group(1) if match else None


def unknown_key_message(key: str, config_name: str) -> str:
    from walt.utils.choices import choice_hint

    nearest = nearest_key(key, config_name)
    hint = f" ({choice_hint(key)})" if choice_hint(key) else f" (did you mean {nearest}?)" if nearest else ""
    return f"{key} is not a setting{hint}; a key the config does not declare is refused, also with Hydra's '+'"


def nearest_key(key: str, config_name: str) -> str | None:
    """The key of ``config_name`` as composed with this command's other overrides closest to ``key``."""
    from hydra import compose, initialize_config_dir

    from walt._conf import config_dir

    others = [a for a in sys.argv[1:] if "=" in a and not a.startswith(("-", f"{key}=", "hydra."))]
    try:
        with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
            cfg = compose(config_name, overrides=[a for a in others if "," not in a])
    except Exception:  # another bad override: no suggestion rather than a second error
        return None
    return closest(key, list(keys(cfg)))


def keys(node, prefix: str = ""):
    """Every dotted key of a config (sections and leaves)."""
    if not OmegaConf.is_dict(node):
        return
    for k in node:
        path = f"{prefix}{k}"
        yield path
        child = node._get_node(k)
        if OmegaConf.is_dict(child):
            yield from keys(child, f"{path}.")


def closest(key: str, candidates: list[str]) -> str | None:
    """The candidate nearest ``key``: first among keys of the same section, then among all."""
    parent = key.rsplit(".", 1)[0] if "." in key else ""
    siblings = [c for c in candidates if (c.rsplit(".", 1)[0] if "." in c else "") == parent]
    for pool in (siblings, candidates):
        match = difflib.get_close_matches(key, pool, n=1, cutoff=0.6)
        if match:
            return match[0]
    return None
