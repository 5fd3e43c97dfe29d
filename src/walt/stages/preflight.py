"""Configuration checks that run before any stage, so a bad combination fails in seconds, not hours."""

from __future__ import annotations

import dataclasses
import re
import typing

from omegaconf import DictConfig, OmegaConf

from walt.experiments import OBJECTIVES, TARGETS, repa_problem
from walt.stages.config_values import BASELINES, CHOICES, COUNTS, FLAGS, NUMBERS, ZERO_ALLOWED
from walt.stages.planner import uses_repa
from walt.utils.config import ConfigError  # re-exported: where the checks raise it


def _models() -> dict:
    from walt.models.planner import PlannerConfig
    from walt.models.tokenizer import TokenizerConfig
    from walt.world_model.model import WorldModelConfig

    return {"tokenizer.model": TokenizerConfig, "planner.model": PlannerConfig, "world_model.model": WorldModelConfig}


def _count_problem(key: str, value, least: int) -> str | None:
    if isinstance(value, bool) or not isinstance(value, int):
        return f"{key}={value!r}: expected an integer >= {least}"
    if value < least:
        return f"{key}={value}: must be >= {least}"
    return None


def _field_problem(key: str, value, hint) -> str | None:
    """A model field's value against its annotation (int, float, bool, str, tuples, Optional)."""
    args = typing.get_args(hint)
    if type(None) in args:
        if value is None:
            return None
        hint = next(a for a in args if a is not type(None))
    origin = typing.get_origin(hint)
    if hint is bool:
        return None if isinstance(value, bool) else f"{key}={value!r}: expected true or false"
    if hint is int:
        return _count_problem(key, value, 0 if key.rsplit(".", 1)[-1] in ZERO_ALLOWED else 1)
    if hint is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        return None if ok else f"{key}={value!r}: expected a number"
    if origin is tuple:
        seq = OmegaConf.to_object(value) if OmegaConf.is_config(value) else value
        positive = isinstance(seq, list | tuple) and all(
            isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in seq
        )
        if not positive:
            return f"{key}={value!r}: expected a list of positive integers"
        if Ellipsis not in args and len(seq) != len(args):
            return f"{key}={seq!r}: expected {len(args)} positive integers"
    return None


def _number_problem(key: str, value, least) -> str | None:
    least, exclusive = least if isinstance(least, tuple) else (least, None)
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f"{key}={value!r}: expected a number"
    if value < least or (exclusive and value == least):
        return f"{key}={value}: must be {'>' if exclusive else '>='} {least:g}"
    return None


def _pool_problem(value) -> str | None:
    if value is None or value == "mean" or re.fullmatch(r"avg[1-9]\d*x[1-9]\d*", str(value)):
        return None
    return f"tokens.pool={value!r}: expected null, mean or avg<h>x<w>"


def check_world(cfg: DictConfig) -> None:
    """The embedded world's options, first: the stage-store paths of everything else are resolved from
    them (``${walt_world:}``), so a bad one would otherwise surface as an interpolation traceback."""
    from walt.data.synth.config import WorldConfig

    world = OmegaConf.select(cfg, "world", default=None)
    if world is None or world.get("kind") != "embedded":
        return
    try:
        WorldConfig.from_dict(OmegaConf.to_container(world, resolve=True))
    except (TypeError, ValueError) as e:
        raise ConfigError(f"world: {e}") from None


def check_values(cfg: DictConfig) -> None:
    """Counts, numbers, choices and model fields of the right type and range, before any stage runs
    (a typo such as ``planner.train.epochs=two`` fails here, not when the planner starts after hours
    of Stage 1)."""
    check_world(cfg)
    problems = []
    for key, least in COUNTS.items():
        value = _select(cfg, key)
        if value is not None and (problem := _count_problem(key, value, least)):
            problems.append(problem)
    for key, least in NUMBERS.items():
        value = _select(cfg, key)
        if value is not None and (problem := _number_problem(key, value, least)):
            problems.append(problem)
    for key, allowed in CHOICES.items():
        value = _select(cfg, key)
        if value is not None and value not in allowed:
            problems.append(f"{key}={value!r}: expected one of {', '.join(map(str, allowed))}")
    for key in FLAGS:
        value = _select(cfg, key)
        if value is not None and not isinstance(value, bool):
            problems.append(f"{key}={value!r}: expected true or false")
    if problem := _pool_problem(OmegaConf.select(cfg, "tokens.pool", default=None)):
        problems.append(problem)
    for section, cls in _models().items():
        fields = OmegaConf.select(cfg, section, default=None)
        if fields is None:
            continue
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            value = fields.get(f.name) if f.name in fields else None
            if f.name in fields and (problem := _field_problem(f"{section}.{f.name}", value, hints[f.name])):
                problems.append(problem)
    problems += _relation_problems(cfg)
    if not problems:  # each value of the right type: what the model configs' own checks say of them
        problems += _dataclass_problems(cfg)
    if problems:
        raise ConfigError("; ".join(problems))


def _relation_problems(cfg: DictConfig) -> list[str]:
    """Values that are valid alone but not together, or not in the shape they must have."""
    problems = []
    seed, data_seed = OmegaConf.select(cfg, "seed"), OmegaConf.select(cfg, "data.seed", default=None)
    if data_seed is not None and data_seed != seed:
        problems.append(
            f"data.seed={data_seed!r} differs from seed={seed!r}: data.seed follows seed (the training stages "
            f"are keyed by seed), so set seed={data_seed!r} instead"
        )
    reach = OmegaConf.select(cfg, "tokenizer.align.scale_reach", default=None)
    if isinstance(reach, int | float) and not isinstance(reach, bool) and reach > 1:
        problems.append(f"tokenizer.align.scale_reach={reach}: a fraction of Stage 1's schedule, in (0, 1]")
    knots = OmegaConf.select(cfg, "tokenizer.jepa.knots", default=None)
    if isinstance(knots, int) and not isinstance(knots, bool) and knots % 2 == 0:
        problems.append(f"tokenizer.jepa.knots={knots}: Simpson's rule needs an odd number of knots")
    predictor = OmegaConf.select(cfg, "tokenizer.jepa.predictor", default=None)
    counts = predictor is not None and all(_is_count(predictor.get(k)) for k in ("hidden", "heads"))
    if counts and predictor.hidden % predictor.heads:
        problems.append(
            f"tokenizer.jepa.predictor.hidden={predictor.hidden} is not divisible by its {predictor.heads} heads"
        )
    for name, spec in (OmegaConf.select(cfg, "data.splits", default=None) or {}).items():
        if spec is None:
            continue
        for key, least in (("num_future_frames", 8), ("frame_interval", 1)):
            value = spec.get(key)
            if value is not None and (problem := _count_problem(f"data.splits.{name}.{key}", value, least)):
                problems.append(problem)
    if OmegaConf.select(cfg, "tokenizer.objective", default=None) == "jepa":  # JEPA-Traj's 14 poses, -1.5 ... 5 s
        frames = (_select(cfg, "data.num_history_frames"), _select(cfg, "data.num_future_frames"))
        for name in ("train", "val"):
            spec = _select(cfg, f"data.splits.{name}")
            future = spec.get("num_future_frames") if spec is not None else None
            if spec is not None and (frames[0], future if future is not None else frames[1]) != (4, 10):
                problems.append(
                    f"JEPA-Traj needs 4 history and 10 future frames (its windows span -1.5 ... 5 s), but the "
                    f"{name} split has {frames[0]} and {future if future is not None else frames[1]}: keep "
                    "data.num_history_frames=4 data.num_future_frames=10"
                )
    grid = OmegaConf.select(cfg, "world_model.grid", default=None) if _external(cfg) else None
    if grid is not None and not (OmegaConf.is_list(grid) and len(grid) == 2 and all(_is_count(v) for v in grid)):
        problems.append(f"world_model.grid={_plain(grid)!r}: expected [h, w], two positive integers")
    if OmegaConf.select(cfg, "callbacks.lr_monitor", default=None) and not OmegaConf.select(cfg, "logger"):
        problems.append("callbacks.lr_monitor needs a logger: with ~logger (no logger) set callbacks=none")
    problems += _external_store_problems(cfg)
    baselines = OmegaConf.select(cfg, "eval.baselines", default=None)
    if baselines is not None:
        unknown = [b for b in baselines if b not in BASELINES] if OmegaConf.is_list(baselines) else [baselines]
        if unknown:
            problems.append(f"eval.baselines: {unknown} are not baselines (expected some of {', '.join(BASELINES)})")
    return problems


def _select(cfg: DictConfig, key: str):
    """``cfg``'s value at ``key``, or ``None`` where there is none (also where a step of the path is a
    list, e.g. ``world_model.grid.size`` with an external world model's ``grid: [h, w]``)."""
    from omegaconf.errors import OmegaConfBaseException

    try:
        return OmegaConf.select(cfg, key, default=None)
    except OmegaConfBaseException:
        return None


def _external_store_problems(cfg: DictConfig) -> list[str]:
    """An external store that exists must be the world model's this run names."""
    import json
    from pathlib import Path

    store = _select(cfg, "world_model.store") if _external(cfg) else None
    manifest = Path(str(store)) / "manifest.json" if store else None
    if manifest is None or not manifest.is_file():
        return []
    try:
        recorded = json.loads(manifest.read_text())["world_model"]
    except (OSError, ValueError, KeyError, TypeError):
        return []  # a damaged manifest: opening the store names it, walt-cache repairs it
    name = _select(cfg, "world_model.name")
    if name is not None and recorded.get("name") != name:
        return [
            f"world_model.name={name!r}, but the store {store} holds the tokens of world model "
            f"{recorded.get('name')!r} (config hash {recorded.get('config_hash')!r}): name that one or another store"
        ]
    return []


def _external(cfg: DictConfig) -> bool:
    return OmegaConf.select(cfg, "world_model.kind", default=None) == "external"


def _is_count(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 1


def _plain(value):
    return OmegaConf.to_container(value) if OmegaConf.is_config(value) else value


def _dataclass_problems(cfg: DictConfig) -> list[str]:
    """Build each model and optimiser config from its section, as its stage will, so that their own
    checks (head sizes, the raster against the token grid, the GroupNorm widths, betas, ...) run now;
    fields the data decides are given values that pass (the token grid has its own check)."""
    from walt.models.optim import OptimConfig
    from walt.models.planner import PlannerConfig
    from walt.models.tokenizer import TokenizerConfig
    from walt.world_model.model import WorldModelConfig

    def fields(section: str) -> dict | None:
        value = OmegaConf.select(cfg, section, default=None)
        if value is None:
            return None
        return {k: v for k, v in OmegaConf.to_container(value, resolve=True).items() if k != "_target_"}

    builds = {
        "tokenizer.model": lambda f: TokenizerConfig(**f),
        "planner.model": lambda f: PlannerConfig(
            num_tokens=8, in_channels=3, cond_channels=1, cond_grid=f.get("cond_pool") or (1, 1), **f
        ),
        **{f"{stage}.optim": lambda f: OptimConfig(**f) for stage in ("world_model", "tokenizer", "planner")},
    }
    if OmegaConf.select(cfg, "world_model.kind", default=None) == "embedded":
        size = OmegaConf.select(cfg, "world_model.grid.size", default=None)
        builds["world_model.model"] = lambda f: WorldModelConfig(
            **{k: v for k, v in f.items() if k in {x.name for x in dataclasses.fields(WorldModelConfig)}}, raster=size
        )
    problems = []
    for section, build in builds.items():
        values = fields(section)
        if values is None:
            continue
        try:
            build(values)
        except (TypeError, ValueError, IndexError) as e:
            where = f"{section} (with world_model.grid.size)" if section == "world_model.model" else section
            problems.append(f"{where}: {e}")
    return problems


NO_TOKENS = (
    "needs world-model tokens, and the embedded world model has none for these logs: give your world "
    "model's token store with world_model=external world_model.name=<name> world_model.store=<dir> "
    "(docs/world.md, 'Using your own world model')"
)


def check_tokens(cfg: DictConfig) -> None:
    """A planner or a WALT tokenizer in this run needs a token store (on NAVSIM logs: an external one)."""
    from walt.stages import stage_plan

    names = {s.name for s in stage_plan(cfg)}
    needs = [n for n in ("tokenizer", "planner") if n in names]
    if "tokenizer" in needs and OmegaConf.select(cfg, "tokenizer.objective") != "walt":
        needs.remove("tokenizer")
    if needs and OmegaConf.select(cfg, "data.token_store", default=None) is None:
        raise ConfigError(f"stage {needs[0]} {NO_TOKENS}")


def condition_grid(cfg: DictConfig) -> tuple[int, int] | None:
    """The (h, w) grid of the tokens the planner is conditioned on, as far as it is known before any stage
    runs: the embedded world model's, an external store's manifest, or ``world_model.grid`` (pooled by
    ``tokens.pool``) for a store walt-cache is about to write; ``None`` when the tokens have no grid."""
    import json
    from pathlib import Path

    from walt.data.token_store import _pooled_grid

    wm = OmegaConf.select(cfg, "world_model")
    if wm is None:
        return None
    if wm.kind == "embedded":
        grid = [int(wm.model.grid)] * 2
        return tuple(_pooled_grid(grid, OmegaConf.select(cfg, "tokens.pool")))
    store = OmegaConf.select(cfg, "world_model.store", default=None)
    manifest = Path(str(store)) / "manifest.json" if store else None
    if manifest is not None and manifest.is_file():
        grid = json.loads(manifest.read_text()).get("grid")
    else:
        grid = _pooled_grid(OmegaConf.select(cfg, "world_model.grid"), OmegaConf.select(cfg, "tokens.pool"))
    return tuple(int(v) for v in grid) if grid else None


def check_condition_grid(cfg: DictConfig) -> None:
    """``planner.model.cond_pool`` / ``cond_pos`` need a token grid that the pooling divides."""
    from walt.stages import stage_plan

    if "planner" not in {s.name for s in stage_plan(cfg)}:
        return
    pool = OmegaConf.select(cfg, "planner.model.cond_pool")
    pos = bool(OmegaConf.select(cfg, "planner.model.cond_pos", default=False))
    grid = condition_grid(cfg)
    if grid is None and (pool is not None or pos):
        if OmegaConf.select(cfg, "world_model.kind") != "external":
            return
        raise ConfigError(
            "the world-model tokens have no grid (neither the store's manifest nor world_model.grid gives one), "
            "but planner.model.cond_pool / cond_pos need one: set world_model.grid=[h,w] when walt-cache encodes, "
            "or planner.model.cond_pool=null planner.model.cond_pos=false"
        )
    if pool is not None and grid is not None and (grid[0] % int(pool[0]) or grid[1] % int(pool[1])):
        raise ConfigError(
            f"planner.model.cond_pool={list(pool)} does not divide the world model's {grid[0]} x {grid[1]} token grid"
        )


def check_splits(cfg: DictConfig) -> None:
    """The splits the plan and eval stages of this run work on exist, before anything trains (they run
    last); a map folder given for real logs exists (without one every lane's limit would be 15 m/s)."""
    from pathlib import Path

    from walt.stages import stage_plan

    names = {s.name for s in stage_plan(cfg)}
    configured = [k for k, v in (OmegaConf.select(cfg, "data.splits") or {}).items() if v is not None]
    wanted = {"plan.split": "plan" in names, "eval.split": bool(names & {"reference", "eval"})}
    for key, used in wanted.items():
        split = OmegaConf.select(cfg, key, default=None)
        if used and split not in configured:
            raise ConfigError(
                f"{key}={split!r} is not a configured split (data.splits has {', '.join(configured)}); point one "
                "at the logs, e.g. data.splits.test.logs_dir=<dir>"
            )
    embedded = OmegaConf.select(cfg, "world.kind") == "embedded"
    if wanted["eval.split"] and embedded and cfg.eval.split not in ("val", "test"):
        raise ConfigError(f"eval.split={cfg.eval.split!r}: the embedded world has metric caches for val and test only")
    maps = OmegaConf.select(cfg, "eval.maps", default=None) if not embedded else None
    if "reference" in names and maps is not None and not Path(str(maps)).is_dir():
        raise ConfigError(f"eval.maps={maps}: no such folder (null: a 15 m/s speed limit on every lane)")


def check(cfg: DictConfig) -> None:
    """Raise :class:`ConfigError` for values of the wrong type, mismatched dimensions and impossible combinations."""
    check_values(cfg)
    check_tokens(cfg)
    check_splits(cfg)
    planner = OmegaConf.select(cfg, "planner")
    if planner is None or planner.target is None:
        return
    if planner.target not in TARGETS:
        raise ConfigError(f"planner.target={planner.target!r}: expected one of {TARGETS}")
    objective = OmegaConf.select(cfg, "tokenizer.objective")
    if planner.target == "latent" and objective is None:
        raise ConfigError(f"planner.target=latent needs a Stage 1 tokenizer (tokenizer.objective: {OBJECTIVES})")
    if uses_repa(cfg) and (problem := repa_problem(planner.target, objective)):
        raise ConfigError(problem)
    check_condition_grid(cfg)
    version = OmegaConf.select(cfg, "eval.version")
    if version is not None and str(version) not in ("v1", "v2", "both"):
        raise ConfigError(f"eval.version={version!r}: expected v1, v2 or both")
