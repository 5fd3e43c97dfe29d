"""Configuration checks that run before any stage, so a bad combination fails in seconds, not hours."""

from __future__ import annotations

from omegaconf import DictConfig, OmegaConf

from walt.experiments import OBJECTIVES, TARGETS, repa_problem
from walt.stages.planner import uses_repa


class ConfigError(ValueError):
    """A configuration that cannot work; the message says which keys and why."""


def check(cfg: DictConfig) -> None:
    """Raise :class:`ConfigError` for mismatched dimensions and impossible combinations."""
    tok = OmegaConf.select(cfg, "tokenizer.model")
    planner = OmegaConf.select(cfg, "planner")
    if tok is not None and tok.num_poses % tok.num_tokens:
        raise ConfigError(
            f"tokenizer.model.num_poses={tok.num_poses} is not divisible into tokenizer.model.num_tokens="
            f"{tok.num_tokens} tokens of equal length"
        )
    if planner is None or planner.target is None:
        return
    if planner.target not in TARGETS:
        raise ConfigError(f"planner.target={planner.target!r}: expected one of {TARGETS}")
    objective = OmegaConf.select(cfg, "tokenizer.objective")
    if planner.target == "latent" and objective is None:
        raise ConfigError(f"planner.target=latent needs a Stage 1 tokenizer (tokenizer.objective: {OBJECTIVES})")
    if uses_repa(cfg):
        if problem := repa_problem(planner.target, objective):
            raise ConfigError(problem)
        if tok.num_poses % tok.num_tokens:
            raise ConfigError("REPA-Traj groups the planner's 8 waypoint tokens by the tokenizer's K tokens")
    pool = OmegaConf.select(cfg, "planner.model.cond_pool")
    wm = OmegaConf.select(cfg, "world_model")
    if pool is not None and wm is not None and wm.kind == "embedded":
        grid = int(wm.model.grid)
        if grid % int(pool[0]) or grid % int(pool[1]):
            raise ConfigError(
                f"planner.model.cond_pool={list(pool)} does not divide the world model's {grid} x {grid} token grid "
                f"(world_model.model.grid={grid})"
            )
    version = OmegaConf.select(cfg, "eval.version")
    if version is not None and str(version) not in ("v1", "v2", "both"):
        raise ConfigError(f"eval.version={version!r}: expected v1, v2 or both")
