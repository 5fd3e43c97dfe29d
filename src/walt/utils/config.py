"""Small helpers for Hydra/OmegaConf configs."""

from __future__ import annotations

from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf


class ConfigError(ValueError):
    """A configuration that cannot work; the message says which keys and why."""


def plain(node: Any) -> Any:
    """A config node as plain Python containers (resolved); anything else unchanged."""
    return OmegaConf.to_container(node, resolve=True) if isinstance(node, (DictConfig, ListConfig)) else node


def arguments(node: Any) -> dict:
    """The constructor arguments of a ``_target_`` config (plain, without ``_target_``)."""
    return {k: v for k, v in plain(node).items() if k != "_target_"}
