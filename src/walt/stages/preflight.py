"""Configuration checks that run before any stage, so a bad combination fails in seconds, not hours.

Each section of the composed config is checked once against its schema (``walt.schema``: types, bounds,
unknown keys, the section's own rules in its dataclass's ``__post_init__``, plug-ins by their class's
``config_class``); this module adds the rules that span sections. Every problem found is raised at once,
in one line: :class:`ConfigError` ``"problem; problem; ..."``.
"""

from __future__ import annotations

import json
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from walt import schema
from walt.models.terms import reads_tokens
from walt.utils.config import ConfigError  # re-exported: where the checks raise it

NO_TOKENS = (
    "needs world-model tokens, and the embedded world model has none for these logs: give your world "
    "model's token store with world_model=external world_model.name=<name> world_model.store=<dir> "
    "(docs/world.md, 'Using your own world model')"
)


def check(cfg: DictConfig, app: str | None = None) -> None:
    """Raise :class:`ConfigError` for values of the wrong type or range, unknown keys, mismatched
    dimensions and impossible combinations; ``app`` is the app's primary config (``train``, ``synth``,
    ``evaluate``, ``cache``; by default the one Hydra composed)."""
    if found := problems(cfg, app):
        raise ConfigError("; ".join(found))


def check_values(cfg: DictConfig, app: str | None = None) -> None:
    """Raise :class:`ConfigError` for what :func:`value_problems` finds (the values alone, not the stages
    this run would run)."""
    if found := value_problems(cfg, app)[0]:
        raise ConfigError("; ".join(found))


def problems(cfg: DictConfig, app: str | None = None) -> list[str]:
    """What :func:`check` raises: the values' problems, or where every value is valid, what the stages
    this run would run need of them."""
    found, values = value_problems(cfg, app)
    if found:
        return found
    return list(dict.fromkeys(_stage_problems(cfg, values)))


def value_problems(cfg: DictConfig, app: str | None = None) -> tuple[list[str], dict | None]:
    """``(problems, the config's plain resolved values)``: each section against its schema, and where
    every section is valid, the rules between sections."""
    root = schema.root_schema(app or _app(cfg))
    # the world first: the stage-store paths of everything else are resolved from it (``${walt_world:}``),
    # so a bad one would otherwise surface as an interpolation error of every path
    world, found = schema.resolved(cfg.get("world"), "world")
    found += schema.value_problems("world", world, schema.hints(root)["world"])
    if found:
        return found, None
    values, found = schema.resolved(cfg, "", skip=schema.UNCHECKED)
    found += schema.problems("", root, values, _filled(values))
    if not found:
        found = _relation_problems(cfg, values)
    return list(dict.fromkeys(found)), values


def _app(cfg: DictConfig) -> str | None:
    """The name of the primary config Hydra composed ``cfg`` from."""
    name = OmegaConf.select(cfg, "hydra.job.config_name", default=None)
    if name is None:
        from hydra.core.hydra_config import HydraConfig

        if HydraConfig.initialized():
            name = HydraConfig.get().job.config_name
    return name


def _filled(values: dict) -> dict[str, schema.Filled]:
    """The values a stage gives the networks from the data, as ones that pass (the token grid has its own
    check, :func:`condition_grid`)."""
    from walt.world_model.bev import DYNAMIC, FUTURE, PRIVILEGED, input_channels

    pool = _get(values, "planner", "model", "cond_pool")
    pair = isinstance(pool, list | tuple) and len(pool) == 2 and all(_is_count(v) for v in pool)
    filled = {
        "planner.model": schema.Filled(
            {"num_tokens": 8, "in_channels": 3, "cond_channels": 1, "cond_grid": tuple(pool) if pair else (1, 1)}
        )
    }
    if _get(values, "world_model", "kind") == "embedded":
        size = _get(values, "world_model", "grid", "size")
        layers = _get(values, "world_model", "privileged") or []
        layers = [x for x in dict.fromkeys(layers) if x in PRIVILEGED] if isinstance(layers, list | tuple) else []
        given = {"in_channels": input_channels(layers), "out_channels": len(DYNAMIC) * FUTURE}
        filled["world_model.model"] = schema.Filled(
            given | ({"raster": size} if _is_count(size) else {}), note="with world_model.grid.size"
        )
    return filled


def _get(values, *keys):
    for key in keys:
        if not isinstance(values, dict):
            return None
        values = values.get(key)
    return values


def _is_count(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 1


# ------------------------------------------------------------------------------ rules that span sections


def _relation_problems(cfg: DictConfig, v: dict) -> list[str]:
    """Values that are valid alone but not together (``v``: the config's plain, resolved values)."""
    found = []
    seed, data_seed = v.get("seed"), _get(v, "data", "seed")
    if data_seed is not None and data_seed != seed:
        found.append(
            f"data.seed={data_seed!r} differs from seed={seed!r}: data.seed follows seed (the training stages "
            f"are keyed by seed), so set seed={data_seed!r} instead"
        )
    if OmegaConf.select(cfg, "callbacks.lr_monitor", default=None) and not OmegaConf.select(cfg, "logger"):
        found.append("callbacks.lr_monitor needs a logger: with ~logger (no logger) set callbacks=none")
    found += _external_store_problems(v)
    found += _baseline_problems(v)
    found += _frame_problems(cfg, v)
    found += _data_shape_problems(v)
    return found


def _data_shape_problems(v: dict) -> list[str]:
    """The networks' sizes that the data fixes: the planned poses and the ego-status channels."""
    from walt.data.navsim.scene import EGO_STATUS_CHANNELS, NUM_TRAJECTORY_POSES

    found = []
    poses = _get(v, "tokenizer", "model", "num_poses")
    if poses is not None and poses != NUM_TRAJECTORY_POSES:
        found.append(
            f"tokenizer.model.num_poses={poses}: expected one of {NUM_TRAJECTORY_POSES} (the data's planned poses)"
        )
    ego = _get(v, "planner", "model", "ego_channels")
    if ego is not None and ego not in (0, EGO_STATUS_CHANNELS):
        found.append(
            f"planner.model.ego_channels={ego}: expected one of 0, {EGO_STATUS_CHANNELS} (none, or the data's "
            "ego status)"
        )
    return found


def _stage_problems(cfg: DictConfig, v: dict) -> list[str]:
    """What the stages this run would run need of the config, and what its tasks say of it."""
    found = []
    names = _stage_names(cfg, found)
    if names is not None:
        found += _token_problems(cfg, v, names)
        found += _split_problems(v, names)
        found += _task_problems(cfg, v)
        if "planner" in names:
            found += _condition_grid_problems(cfg)
    return found


def _terms(cfg: DictConfig) -> list[type]:
    from walt.stages.tokenizer import term_classes

    return term_classes(cfg)


def _stage_names(cfg: DictConfig, found: list[str]) -> set[str] | None:
    from walt.stages import stage_plan

    try:
        return {s.name for s in stage_plan(cfg)}
    except ConfigError as e:
        found.append(f"stage={cfg.stage!r}: {e}")
        return None


def _baseline_problems(v: dict) -> list[str]:
    from walt.eval.split import BASELINES

    baselines = _get(v, "eval", "baselines")
    unknown = [b for b in baselines or () if b not in BASELINES]
    if unknown:
        return [f"eval.baselines: {unknown} are not baselines (expected some of {', '.join(BASELINES)})"]
    return []


def _frame_problems(cfg: DictConfig, v: dict) -> list[str]:
    """A loss term with ``frames = (history, future)`` needs exactly those frames in the train and val
    splits (JEPA-Traj's 14 poses, -1.5 ... 5 s)."""
    found = []
    history, future = _get(v, "data", "num_history_frames"), _get(v, "data", "num_future_frames")
    for cls in dict.fromkeys(_terms(cfg)):
        frames = getattr(cls, "frames", None)
        if frames is None:
            continue
        h, f = frames
        reason = getattr(cls, "frames_reason", None) or f"{cls.__name__} needs {h} history and {f} future frames"
        for name in ("train", "val"):
            spec = _get(v, "data", "splits", name)
            if spec is None:
                continue
            has = (history, spec.get("num_future_frames") or future)
            if has != (h, f):
                found.append(
                    f"{reason}, but the {name} split has {has[0]} and {has[1]}: keep "
                    f"data.num_history_frames={h} data.num_future_frames={f}"
                )
    return found


def _token_problems(cfg: DictConfig, v: dict, names: set[str]) -> list[str]:
    """A planner, or a tokenizer with a term that reads the world model's tokens, needs a token store
    (on NAVSIM logs: an external one)."""
    needs = [n for n in ("tokenizer", "planner") if n in names]
    if "tokenizer" in needs and not reads_tokens(_terms(cfg)):
        needs.remove("tokenizer")
    if needs and _get(v, "data", "token_store") is None:
        return [f"stage {needs[0]} {NO_TOKENS}"]
    return []


def _split_problems(v: dict, names: set[str]) -> list[str]:
    """The splits the plan and eval stages of this run work on exist, before anything trains (they run
    last); a map folder given for real logs exists (without one every lane's limit would be 15 m/s)."""
    found = []
    configured = [k for k, s in (_get(v, "data", "splits") or {}).items() if s is not None]
    wanted = {("plan", "split"): "plan" in names, ("eval", "split"): bool(names & {"reference", "eval"})}
    for key, used in wanted.items():
        split = _get(v, *key)
        if used and split not in configured:
            found.append(
                f"{'.'.join(key)}={split!r} is not a configured split (data.splits has {', '.join(configured)}); "
                "point one at the logs, e.g. data.splits.test.logs_dir=<dir>"
            )
    embedded = _get(v, "world", "kind") == "embedded"
    split = _get(v, "eval", "split")
    if wanted[("eval", "split")] and embedded and split not in ("val", "test"):
        found.append(f"eval.split={split!r}: the embedded world has metric caches for val and test only")
    maps = _get(v, "eval", "maps") if not embedded else None
    if "reference" in names and maps is not None and not Path(str(maps)).is_dir():
        found.append(f"eval.maps={maps}: no such folder (null: a 15 m/s speed limit on every lane)")
    return found


def _task_problems(cfg: DictConfig, v: dict) -> list[str]:
    """What the training tasks say of the config they are given (``config_problems(cfg)`` of the classes
    ``tokenizer.task`` and, for a planner with a target, ``planner.task`` name: REPA-Traj's teacher, ...)."""
    from walt.tasks import PlannerTask, TokenizerTask

    found = []
    for stage, base in (("tokenizer", TokenizerTask), ("planner", PlannerTask)):
        task = _get(v, stage, "task")
        if task is None or (stage == "planner" and _get(v, "planner", "target") is None):
            continue
        cls = schema.load_class(task)
        if not (isinstance(cls, type) and issubclass(cls, base)):
            found.append(f"{stage}.task={task}: not a {base.__name__} (walt.tasks)")
            continue
        found += cls.config_problems(cfg)
    return found


def _external_store_problems(v: dict) -> list[str]:
    """An external store that exists must be the world model's this run names."""
    wm = v.get("world_model") or {}
    store = wm.get("store") if wm.get("kind") == "external" else None
    manifest = Path(str(store)) / "manifest.json" if store else None
    if manifest is None or not manifest.is_file():
        return []
    try:
        recorded = json.loads(manifest.read_text())["world_model"]
    except (OSError, ValueError, KeyError, TypeError):
        return []  # a damaged manifest: opening the store names it, walt-cache repairs it
    name = wm.get("name")
    if name is not None and recorded.get("name") != name:
        return [
            f"world_model.name={name!r}, but the store {store} holds the tokens of world model "
            f"{recorded.get('name')!r} (config hash {recorded.get('config_hash')!r}): name that one or another store"
        ]
    return []


def condition_grid(cfg: DictConfig) -> tuple[int, int] | None:
    """The (h, w) grid of the tokens the planner is conditioned on, as far as it is known before any stage
    runs: the embedded world model's, an external store's manifest, or ``world_model.grid`` (pooled by
    ``tokens.pool``) for a store walt-cache is about to write; ``None`` when the tokens have no grid."""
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


def _condition_grid_problems(cfg: DictConfig) -> list[str]:
    """``planner.model.cond_pool`` / ``cond_pos`` need a token grid that the pooling divides."""
    pool = OmegaConf.select(cfg, "planner.model.cond_pool", default=None)
    pos = bool(OmegaConf.select(cfg, "planner.model.cond_pos", default=False))
    grid = condition_grid(cfg)
    if grid is None and (pool is not None or pos):
        if OmegaConf.select(cfg, "world_model.kind") != "external":
            return []
        return [
            "the world-model tokens have no grid (neither the store's manifest nor world_model.grid gives one), "
            "but planner.model.cond_pool / cond_pos need one: set world_model.grid=[h,w] when walt-cache encodes, "
            "or planner.model.cond_pool=null planner.model.cond_pos=false"
        ]
    if pool is not None and grid is not None and (grid[0] % int(pool[0]) or grid[1] % int(pool[1])):
        return [
            f"planner.model.cond_pool={list(pool)} does not divide the world model's {grid[0]} x {grid[1]} token grid"
        ]
    return []
