"""The config schema (walt.schema): each kind of value, bound, unknown key and plug-in has a known
message; and the composed configs are checked by it at start-up (walt.stages.preflight.check)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from omegaconf import OmegaConf, open_dict

from walt import schema
from walt._conf import config_dir
from walt.schema import Filled, Plugin, count, matching, nonneg, positive, problems

# --------------------------------------------------------------------------- schemas with known answers


@dataclass(frozen=True, kw_only=True)
class Inner:
    hidden: int = count(8)
    heads: int = count(2)

    def __post_init__(self) -> None:
        if self.hidden % self.heads:
            raise ValueError(f"hidden {self.hidden} is not divisible by {self.heads} heads")


@dataclass(frozen=True, kw_only=True)
class Section:
    flag: bool = False
    n: int = count(1)
    seed: int = count(0, least=0)
    rate: float = positive(1.0)
    weight: float = nonneg(0.0)
    name: str = "x"
    mode: Literal["a", "b"] = "a"
    size: int | None = count(None)
    pool: tuple[int, int] | None = None
    shape: tuple[int, ...] = (1,)
    betas: tuple[float, float] = (0.9, 0.99)
    names: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    anything: Any = None
    pattern: str | None = matching(None, r"avg[1-9]\d*", "null or avg<n>")
    inner: Inner = field(default_factory=Inner)
    either: int | str = 0
    knots: int = 3

    def __post_init__(self) -> None:
        if self.knots % 2 == 0:
            raise ValueError(f"knots={self.knots}: must be odd")


def _one(values: dict) -> list[str]:
    return problems("sec", Section, values)


def test_valid_values_have_no_problem():
    values = {"flag": True, "n": 3, "rate": 2, "pool": [4, 4], "shape": [1, 2, 3], "names": ["a"], "counts": {"a": 1}}
    assert _one(values | {"anything": {"x": [1]}, "pattern": "avg4", "inner": {"hidden": 8, "heads": 4}}) == []
    assert _one({"size": None, "pool": None, "pattern": None, "either": "s"}) == []


def test_an_unknown_key_names_the_nearest_valid_key():
    assert _one({"flagg": True}) == ["sec.flagg: not a setting of sec (did you mean sec.flag?)"]
    assert _one({"inner": {"head": 2}}) == [
        "sec.inner.head: not a setting of sec.inner (did you mean sec.inner.heads?)"
    ]
    assert _one({"zzzz": 1}) == [
        "sec.zzzz: not a setting of sec (its settings: anything, betas, counts, either, flag, inner, knots, mode, n, "
        "name, names, pattern, pool, rate, seed, shape, size, weight)"
    ]


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"flag": 1}, "sec.flag=1: expected true or false"),
        ({"flag": "yes"}, "sec.flag='yes': expected true or false"),
        ({"n": True}, "sec.n=True: expected an integer >= 1"),
        ({"n": 1.5}, "sec.n=1.5: expected an integer >= 1"),
        ({"n": "two"}, "sec.n='two': expected an integer >= 1"),
        ({"seed": 1.5}, "sec.seed=1.5: expected an integer >= 0"),
        ({"rate": "x"}, "sec.rate='x': expected a number"),
        ({"rate": False}, "sec.rate=False: expected a number"),
        ({"name": 3}, "sec.name=3: expected a string (quote it: sec.name='3')"),
        ({"mode": "c"}, "sec.mode='c': expected one of a, b"),
        ({"size": "x"}, "sec.size='x': expected an integer >= 1"),
        ({"pool": [4, 0]}, "sec.pool=[4, 0]: expected a list of positive integers"),
        ({"pool": [4]}, "sec.pool=[4]: expected 2 positive integers"),
        ({"pool": "4x4"}, "sec.pool='4x4': expected a list of positive integers"),
        ({"shape": [1, True]}, "sec.shape=[1, True]: expected a list of positive integers"),
        ({"betas": [0.9, "x"]}, "sec.betas=[0.9, 'x']: expected a list of numbers"),
        ({"betas": [0.9]}, "sec.betas=[0.9]: expected 2 numbers"),
        ({"names": "a"}, "sec.names='a': expected a list"),
        ({"names": ["a", 1]}, "sec.names[1]=1: expected a string (quote it: sec.names[1]='1')"),
        ({"counts": [1]}, "sec.counts=[1]: expected a mapping"),
        ({"counts": {"a": "x"}}, "sec.counts.a='x': expected an integer"),
        ({"inner": 3}, "sec.inner=3: expected a mapping of settings"),
        ({"inner": {"heads": "x"}}, "sec.inner.heads='x': expected an integer >= 1"),
        ({"either": 1.5}, "sec.either=1.5: expected an integer or a string"),
        ({"pattern": "max"}, "sec.pattern='max': expected null or avg<n>"),
        ({"pattern": 3}, "sec.pattern=3: expected null or avg<n>"),
        ({"n": 0}, "sec.n=0: must be >= 1"),
        ({"seed": -1}, "sec.seed=-1: must be >= 0"),
        ({"rate": 0}, "sec.rate=0: must be > 0"),
        ({"weight": -0.1}, "sec.weight=-0.1: must be >= 0"),
        ({"size": 0}, "sec.size=0: must be >= 1"),
        ({"n": "???"}, "sec.n: no value (???): give one, e.g. sec.n=<value>"),
    ],
)
def test_each_kind_of_bad_value_has_its_message(values, message):
    assert _one(values) == [message]


def test_every_problem_is_reported_and_the_post_init_runs_only_on_valid_fields():
    assert _one({"n": 0, "rate": "x", "knots": 4}) == ["sec.n=0: must be >= 1", "sec.rate='x': expected a number"]
    # the section's own rules, once every field is valid: a message naming a field gets the full key
    assert _one({"knots": 4}) == ["sec.knots=4: must be odd"]
    assert _one({"inner": {"hidden": 6, "heads": 4}}) == ["sec.inner: hidden 6 is not divisible by 4 heads"]


@dataclass(frozen=True, kw_only=True)
class Required:
    lr: float
    refused = {"max_epochs": "epochs are <stage>.train.epochs"}


def test_a_missing_key_and_a_refused_key():
    assert problems("opt", Required, {}) == ["opt.lr: missing"]
    assert problems("opt", Required, {"lr": 1, "max_epochs": 3}) == [
        "opt.max_epochs: refused: epochs are <stage>.train.epochs"
    ]


@dataclass(frozen=True, kw_only=True)
class Cat:
    kind: Literal["cat"]
    lives: int = count(9)


@dataclass(frozen=True, kw_only=True)
class Dog:
    kind: Literal["dog"]
    bark: bool = True


def test_a_union_of_sections_is_told_apart_by_kind():
    assert schema.value_problems("pet", {"kind": "cat", "lives": 3}, Cat | Dog) == []
    assert schema.value_problems("pet", {"kind": "dog", "lives": 3}, Cat | Dog) == [
        "pet.lives: not a setting of pet (its settings: bark, kind)"
    ]
    assert schema.value_problems("pet", {"kind": "cow"}, Cat | Dog) == ["pet.kind='cow': expected one of cat, dog"]


# ------------------------------------------------------------------------------------------------ plug-ins


@dataclass(frozen=True)
class NetConfig:
    num_tokens: int  # filled in by the stage
    hidden: int = count(32)
    heads: int = count(4)
    dropout: float = nonneg(0.0)

    def __post_init__(self) -> None:
        if self.hidden % self.heads:
            raise ValueError(f"hidden {self.hidden} is not divisible by {self.heads} heads")


class Net:
    config_class = NetConfig

    def __init__(self, **fields):
        self.cfg = NetConfig(**fields)


class Plain:
    def __init__(self, width: int, name: str = "p", scale: float = 1.0):
        pass


class Open:
    def __init__(self, width: int = 1, **anything):
        pass


@dataclass(frozen=True, kw_only=True)
class Host:
    model: Plugin
    terms: dict[str, Plugin] = field(default_factory=dict)


def _target(cls: type) -> str:
    return f"{__name__}.{cls.__name__}"


def test_a_plugin_is_checked_by_its_config_class():
    filled = {"host.model": Filled({"num_tokens": 8})}
    net = {"_target_": _target(Net), "hidden": 32, "heads": 4}
    assert problems("host", Host, {"model": net}, filled) == []
    assert problems("host", Host, {"model": net | {"heads": 0}}, filled) == ["host.model.heads=0: must be >= 1"]
    assert problems("host", Host, {"model": net | {"head": 2}}, filled) == [
        "host.model.head: not a setting of host.model (did you mean host.model.heads?)"
    ]
    assert problems("host", Host, {"model": net | {"heads": 3}}, filled) == [
        "host.model: hidden 32 is not divisible by 3 heads"  # its __post_init__, with the filled-in values
    ]
    assert problems("host", Host, {"model": net | {"num_tokens": 4}}, filled) == [
        "host.model.num_tokens: set by the stage from the data, not a setting of host.model"
    ]
    assert problems("host", Host, {"model": net}) == ["host.model.num_tokens: missing"]  # not filled in
    noted = {"host.model": Filled({"num_tokens": 8}, note="with the data")}
    assert problems("host", Host, {"model": net | {"heads": 3}}, noted) == [
        "host.model (with the data): hidden 32 is not divisible by 3 heads"
    ]


def test_a_plugin_without_config_class_is_checked_by_its_constructor():
    plain = {"_target_": _target(Plain), "width": 3}
    assert problems("host", Host, {"model": plain | {"name": "q", "scale": 2}}) == []
    assert problems("host", Host, {"model": plain | {"widht": 3}}) == [
        "host.model.widht: not a setting of host.model (did you mean host.model.width?)"
    ]
    assert problems("host", Host, {"model": plain | {"width": "x"}}) == ["host.model.width='x': expected an integer"]
    assert problems("host", Host, {"model": {"_target_": _target(Open), "anything": 1, "width": 2}}) == []
    assert problems("host", Host, {"terms": {"a": plain, "b": plain | {"scale": "x"}}, "model": plain}) == [
        "host.terms.b.scale='x': expected a number"
    ]


def test_a_plugin_needs_an_importable_target():
    assert problems("host", Host, {"model": {"hidden": 3}}) == [
        "host.model={'hidden': 3}: expected a mapping with a _target_ (the class) and its settings"
    ]
    (message,) = problems("host", Host, {"model": {"_target_": "walt.no_such_module.Net"}})
    assert message.startswith("host.model._target_='walt.no_such_module.Net': cannot import it (ModuleNotFoundError")
    (message,) = problems("host", Host, {"model": {"_target_": f"{__name__}.NoSuchClass"}})
    assert message.startswith(f"host.model._target_='{__name__}.NoSuchClass': cannot import it (AttributeError")


def test_unresolvable_values_are_named_once():
    cfg = OmegaConf.create({"a": {"b": "${nowhere}", "c": 1}, "d": "???", "e": "${nowhere}"})
    values, found = schema.resolved(cfg)
    assert values["a"]["b"] is schema.UNRESOLVED and values["a"]["c"] == 1 and values["d"] == "???"
    assert found == ["a.b: Interpolation key 'nowhere' not found"]  # e's is the same cause


# ------------------------------------------------------------------------------- the composed configs


def _compose(tmp_path, overrides=(), name="train"):
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose(name, overrides=[f"paths.root={tmp_path}", *overrides], return_hydra_config=True)
    with open_dict(cfg):
        cfg.hydra.runtime.output_dir = str(tmp_path / "run")
        cfg.hydra.runtime.cwd = str(tmp_path)
    HydraConfig.instance().set_config(cfg)
    return cfg


def _problem(tmp_path, overrides, name="train") -> str:
    from walt.stages.preflight import ConfigError, check

    with pytest.raises(ConfigError) as err:
        check(_compose(tmp_path, overrides, name))
    assert "\n" not in str(err.value)  # one line
    return str(err.value)


def test_a_key_hydra_lets_through_is_refused_with_the_nearest_key(tmp_path):
    message = _problem(tmp_path, ["experiment=ae", "scale=tiny", "+tokenizer.lamda_align=0.1"])
    assert message == "tokenizer.lamda_align: not a setting of tokenizer (did you mean tokenizer.lambda_rec?)"
    message = _problem(tmp_path, ["experiment=ae", "scale=tiny", "+planner.flow.step=3"])
    assert message == "planner.flow.step: not a setting of planner.flow (did you mean planner.flow.steps?)"
    assert _problem(tmp_path, ["+sed=1"]) == "sed: not a setting of the config (did you mean seed?)"


@pytest.mark.parametrize("key", ["fast_dev_run=true", "max_epochs=1", "limit_train_batches=2", "gradient_clip_val=1"])
def test_trainer_keys_that_change_what_is_trained_are_refused(tmp_path, key):
    message = _problem(tmp_path, ["experiment=ae", "scale=tiny", f"+trainer.{key}"])
    name = key.split("=")[0]
    assert message.startswith(f"trainer.{name}: refused: it changes what a stage trains but is not part of")
    assert "epochs are <stage>.train.epochs" in message


def test_other_trainer_keys_are_unknown(tmp_path):
    message = _problem(tmp_path, ["+trainer.log_every_n_step=5"])
    assert message == "trainer.log_every_n_step: not a setting of trainer (did you mean trainer.log_every_n_steps?)"


def test_each_app_has_its_root(tmp_path):
    from walt.stages.preflight import check

    check(_compose(tmp_path, ["preview=2"], "synth"))
    check(_compose(tmp_path, ["version=v1"], "evaluate"))
    assert _problem(tmp_path, ["+preview=2"]).startswith("preview: not a setting of the config")
    assert "version='v3': expected one of v1, v2, both" in _problem(tmp_path, ["version=v3"], "evaluate")


def test_values_problems_are_all_reported_in_one_line(tmp_path):
    message = _problem(tmp_path, ["tokens.dtype=int8", "planner.train.epochs=0", "+paths.rooot=x"])
    assert message.split("; ") == [
        "paths.rooot: not a setting of paths (did you mean paths.root?)",
        "tokens.dtype='int8': expected one of float16, float32",
        "planner.train.epochs=0: must be >= 1",
    ]


def test_a_bad_world_is_named_before_the_paths_it_keys(tmp_path):
    assert _problem(tmp_path, ["world.seed=-1", "tokens.dtype=int8"]) == "world.seed=-1: must be >= 0"


def test_a_missing_external_value_is_named(tmp_path):
    message = _problem(tmp_path, ["world_model=external", f"world_model.store={tmp_path}/s"])
    assert "world_model.name: no value (???)" in message


def test_the_optimiser_ranges(tmp_path):
    assert _problem(tmp_path, ["planner.optim.lr=0"]) == "planner.optim.lr=0: must be > 0"
    assert _problem(tmp_path, ["tokenizer.optim.weight_decay=-1"]) == "tokenizer.optim.weight_decay=-1: must be >= 0"
    assert (
        _problem(tmp_path, ["world_model.optim.warmup_steps=-5"]) == "world_model.optim.warmup_steps=-5: must be >= 0"
    )
    message = _problem(tmp_path, ["planner.optim.schedule=linear"])
    assert message == "planner.optim.schedule='linear': expected one of constant, cosine"


def test_the_optimiser_config_checks_its_ranges_itself():
    from walt.models.optim import OptimConfig

    for bad, message in [({"lr": 0}, "lr=0: must be > 0"), ({"weight_decay": -1}, "weight_decay=-1: must be >= 0")]:
        with pytest.raises(ValueError, match=message):
            OptimConfig(**({"lr": 1e-3, "weight_decay": 0.0} | bad))
    with pytest.raises(ValueError, match="warmup_steps=-1: must be >= 0"):
        OptimConfig(lr=1e-3, weight_decay=0.0, warmup_steps=-1)


# loss-term plug-ins of this module's own, to check the rules a term class declares (frames, needs)


@dataclass(frozen=True)
class WindowConfig:
    weight: float = nonneg(1.0)
    knots: int = count(3, least=3)

    def __post_init__(self) -> None:
        if self.knots % 2 == 0:
            raise ValueError(f"knots={self.knots}: Simpson's rule needs an odd number of knots")


class WindowTerm:
    config_class = WindowConfig
    frames = (4, 12)
    frames_reason = "Windowed needs 4 history and 12 future frames"


class TokenTerm:
    needs = ("wm_tokens",)

    def __init__(self, context=None, weight: float = 1.0):
        pass


def _with_term(cfg, name: str, cls: type, **settings):
    with open_dict(cfg):
        cfg.tokenizer.terms[name] = {"_target_": _target(cls), **settings}
    return cfg


def test_a_term_is_checked_by_its_class(tmp_path):
    from walt.stages.preflight import ConfigError, check

    cfg = _with_term(_compose(tmp_path, ["experiment=ae", "scale=tiny"]), "window", WindowTerm, knots=4)
    with pytest.raises(ConfigError, match=r"^tokenizer\.terms\.window\.knots=4: Simpson's rule needs an odd"):
        check(cfg)
    cfg = _with_term(_compose(tmp_path, ["experiment=ae", "scale=tiny"]), "window", WindowTerm, wieght=1)
    with pytest.raises(
        ConfigError, match=r"tokenizer\.terms\.window\.wieght: .*did you mean tokenizer\.terms\.window\.weight"
    ):
        check(cfg)


def test_a_term_with_frames_needs_those_frames(tmp_path):
    from walt.stages.preflight import ConfigError, check

    cfg = _with_term(_compose(tmp_path, ["experiment=ae", "scale=tiny"]), "window", WindowTerm)
    with pytest.raises(
        ConfigError, match="Windowed needs 4 history and 12 future frames, but the train split has 4 and 10"
    ):
        check(cfg)
    check(_with_term(_compose(tmp_path, ["experiment=ae", "scale=tiny", "data.num_future_frames=12"]), "w", WindowTerm))


def test_a_term_that_reads_tokens_needs_a_token_store(tmp_path):
    from walt.stages.preflight import ConfigError, check

    check(_with_term(_compose(tmp_path, ["data=navsim", "experiment=ae", "stage=tokenizer"]), "t", Plain, width=1))
    cfg = _with_term(_compose(tmp_path, ["data=navsim", "experiment=ae", "stage=tokenizer"]), "t", TokenTerm)
    with pytest.raises(ConfigError, match="^stage tokenizer needs world-model tokens"):
        check(cfg)
