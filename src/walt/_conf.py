"""Locate the Hydra config directory, for source checkouts, editable installs and wheels.

Hydra turns a relative ``config_path`` into a ``pkg://`` path when the app starts from a console
script, which breaks a top-level ``conf/``. The entry points therefore hand Hydra an absolute path.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

ENV_VAR = "WALT_CONFIG_DIR"


def _stage_help() -> str:
    from walt.stages import stage_help

    return stage_help()


def _world_dir(*, _root_) -> str:
    from walt.stages.world import world_entry

    if _root_.world.kind != "embedded":
        raise ValueError(
            f"data=embedded reads the embedded world, but world.kind={_root_.world.kind}; use world=embedded"
        )
    return str(world_entry(_root_.paths.store, _root_.world).path)


def _world_path(sub: str, *, _root_) -> str | None:
    """``<embedded world's store entry>/<sub>``; ``None`` for real logs (nothing generated)."""
    if _root_.world.kind != "embedded":
        return None
    return str(Path(_world_dir(_root_=_root_)) / sub)


def _tokens_dir(*, _root_) -> str:
    from walt.stages.tokens import token_store_path

    return token_store_path(_root_)


def _world_model_hash(*, _root_) -> str | None:
    from walt.stages.tokens import token_store_hash

    return token_store_hash(_root_)


def register_resolvers() -> None:
    """OmegaConf resolvers walt's configs use.

    ``${walt_stages:}`` lists the registered stages; ``${walt_cwd:}`` is the folder walt-train
    was started in (unlike ``${hydra:runtime.cwd}`` it also resolves while Hydra sets up a sweep);
    ``${walt_world:}``, ``${walt_tokens:}`` and ``${walt_world_model_hash:}`` name the stage-store
    folders (and the world-model hash) the config's embedded world, world model and tokens have.
    """
    from omegaconf import OmegaConf

    OmegaConf.register_new_resolver("walt_stages", _stage_help, replace=True)
    OmegaConf.register_new_resolver("walt_cwd", os.getcwd, replace=True)
    OmegaConf.register_new_resolver("walt_world", _world_dir, replace=True)
    OmegaConf.register_new_resolver("walt_world_path", _world_path, replace=True)
    OmegaConf.register_new_resolver("walt_tokens", _tokens_dir, replace=True)
    OmegaConf.register_new_resolver("walt_world_model_hash", _world_model_hash, replace=True)


def config_dir() -> str:
    """Absolute path of the directory holding ``train.yaml`` (and walt's resolvers registered).

    Order: ``$WALT_CONFIG_DIR``; the ``walt/conf`` shipped inside a wheel; ``<checkout>/conf`` of a
    source checkout or editable install.
    """
    register_resolvers()
    if env := os.environ.get(ENV_VAR):
        path = Path(env).expanduser().resolve()
        if not (path / "train.yaml").is_file():
            raise FileNotFoundError(f"{ENV_VAR}={env} does not contain train.yaml")
        return str(path)
    packaged = resources.files("walt") / "conf"
    if packaged.is_dir() and (packaged / "train.yaml").is_file():
        return str(Path(str(packaged)).resolve())
    checkout = Path(__file__).resolve().parents[2] / "conf"
    if (checkout / "train.yaml").is_file():
        return str(checkout)
    raise FileNotFoundError(
        f"walt's config directory was not found (looked in {packaged} and {checkout}); set {ENV_VAR}"
    )
