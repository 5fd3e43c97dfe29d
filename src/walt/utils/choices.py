"""Which config-group choice declares a key: a key that is not a setting of the composed config may be one
of another choice's (``planner.repa.weight`` exists with ``planner/objective=repa``), and saying so is the
fix a user needs, rather than the nearest key of the choice they have."""

from __future__ import annotations

import functools
from pathlib import Path


@functools.lru_cache(maxsize=1)
def choice_keys() -> dict[str, list[str]]:
    """``{dotted key: ["group=option", ...]}`` for every key an option file of a config group sets."""
    from omegaconf import OmegaConf

    from walt._conf import config_dir

    root = Path(config_dir())
    out: dict[str, list[str]] = {}
    for path in sorted(root.rglob("*.yaml")):
        group = path.parent.relative_to(root).as_posix()
        if group == "." or group.startswith(("experiment", "scale", "hydra")) or "/scale" in f"/{group}":
            continue
        first = path.read_text().splitlines()[:1]
        package = first[0].split("@package", 1)[1].strip() if first and "@package" in first[0] else group
        package = package.replace("/", ".")
        node = OmegaConf.to_container(OmegaConf.load(path))
        for key in _keys(node or {}, "" if package == "_global_" else f"{package}."):
            out.setdefault(key, []).append(f"{group}={path.stem}")
    return out


def _keys(node: dict, prefix: str):
    for k, v in node.items():
        if k == "defaults":
            continue
        yield f"{prefix}{k}"
        if isinstance(v, dict):
            yield from _keys(v, f"{prefix}{k}.")


def choice_hint(key: str) -> str | None:
    """``"exists with planner/objective=repa"`` for a key another choice declares, else ``None``."""
    choices = choice_keys().get(key)
    return f"exists with {' or '.join(choices)}" if choices else None
