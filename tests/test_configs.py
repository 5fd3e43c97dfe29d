"""Every shipped config composes; the data, trainer and every experiment's tasks instantiate from it;
the code's defaults are the YAML's; derived values are derived and dead keys are gone."""

import re
from pathlib import Path

import hydra
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import OmegaConf, open_dict

from walt._conf import config_dir
from walt.experiments import EXPERIMENTS

CONF = Path(config_dir())
GROUPS = {d.name: sorted(p.stem for p in d.glob("*.yaml")) for d in CONF.iterdir() if d.is_dir()}
GROUPS |= {
    f"{s}/objective": sorted(p.stem for p in (CONF / s / "objective").glob("*.yaml")) for s in ("tokenizer", "planner")
}
OPTIONS = [(group, option) for group, options in sorted(GROUPS.items()) for option in options]


def _compose(tmp_path, overrides=()):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("train", overrides=[f"paths.root={tmp_path}", *overrides], return_hydra_config=True)
    with open_dict(cfg):
        cfg.hydra.runtime.output_dir = str(tmp_path / "run")
        cfg.hydra.runtime.cwd = str(tmp_path)
    HydraConfig.instance().set_config(cfg)
    return cfg


def test_primary_config_defaults(tmp_path):
    cfg = _compose(tmp_path)
    assert cfg.stage == "all" and cfg.seed == 0 and cfg.world.seed == 0 and cfg.world_model.seed == 0
    assert cfg.world.kind == "embedded" and cfg.data.splits.train.logs_dir.endswith("navsim_logs/train")
    assert cfg.paths.store == f"{tmp_path}/store"
    assert OmegaConf.select(cfg, "experiment") is None


def test_progress_switches_do_not_name_a_sweeps_run_folders(tmp_path):
    """A sweep's run folders are named by its overrides (override_dirname): a progress bar switched off is not
    part of what a run is, so every ``*.progress`` of the config is left out of the name."""
    cfg = _compose(tmp_path)
    plain = OmegaConf.to_container(cfg, resolve=False)
    plain.pop("hydra")

    def progress_keys(node, prefix=""):
        for key, value in node.items():
            if isinstance(value, dict):
                yield from progress_keys(value, f"{prefix}{key}.")
            elif key == "progress":
                yield prefix + key

    keys = sorted(progress_keys(plain))
    assert "plan.progress" in keys and "eval.progress" in keys
    assert set(keys) <= set(cfg.hydra.job.config.override_dirname.exclude_keys)


@pytest.mark.parametrize(("group", "option"), OPTIONS, ids=[f"{g}={o}" for g, o in OPTIONS])
def test_every_option_composes(tmp_path, group, option):
    pair = {  # options that need a partner or values of the user's
        ("world", "navsim"): ["data=navsim"],
        ("world_model", "external"): ["world_model.name=mine", f"world_model.store={tmp_path}/store"],
    }.get((group, option), [])
    cfg = _compose(tmp_path, [f"{group}={option}", *pair])
    OmegaConf.to_container(cfg, resolve=True)  # every interpolation resolves


@pytest.mark.parametrize("trainer", ["cpu", "default", "ddp_cpu", "gpu", "ddp"])
def test_trainers_instantiate(tmp_path, trainer):
    cfg = _compose(tmp_path, [f"trainer={trainer}", "trainer.enable_progress_bar=false"])
    if cfg.trainer.accelerator == "gpu" and not torch.cuda.is_available():
        assert trainer in ("gpu", "ddp")
        return
    t = instantiate(cfg.trainer, logger=False, enable_checkpointing=False)
    assert t.num_devices == (2 if trainer == "ddp_cpu" else 1)
    if trainer == "ddp_cpu":
        assert type(t.strategy).__name__ == "DDPStrategy" and t.strategy._start_method == "spawn"


@pytest.mark.parametrize("scale", sorted(GROUPS["scale"]))
def test_data_config_instantiates_on_real_layout(tmp_path, openscene_root, scale):
    overrides = [f"scale={scale}", "data=navsim", f"paths.openscene={openscene_root}", "data.progress=false"]
    cfg = _compose(tmp_path, overrides)
    dm = instantiate(cfg.data, batch_size=cfg.planner.train.batch_size)
    dm.setup()
    assert set(dm.datasets) == {"train", "test"} and len(dm.datasets["train"]) > 0
    assert dm.batch_size == cfg.planner.train.batch_size and dm.seed == cfg.seed


# ------------------------------------------------------------------------------- configs are the constructors

TERMS = {  # experiment -> (Stage 1 loss terms, Stage 2 loss terms)
    "raw": (None, {"flow"}),
    "ae": ({"rec"}, {"flow"}),
    "jepa": ({"rec", "jepa_pred", "sigreg"}, {"flow"}),
    "repa": ({"rec", "jepa_pred", "sigreg"}, {"flow", "repa"}),
    "walt": ({"rec", "align", "align_s2t", "align_t2s"}, {"flow"}),
    "blind": (None, {"flow"}),
}


def _batch(n=8, grid=8, channels=16):
    g = torch.Generator().manual_seed(0)
    future = torch.cumsum(torch.rand(n, 10, 3, generator=g), 1)
    return {
        "trajectory": future[:, :8],
        "history": torch.zeros(n, 4, 3),
        "future": future,
        "wm_tokens": torch.randn(n, grid * grid, channels, generator=g),
        "ego_status": torch.randn(n, 8, generator=g),
        "scene_idx": torch.arange(n),
        "log_idx": torch.arange(n) // 2,
    }


def test_the_experiments_are_the_shipped_configs():
    assert set(EXPERIMENTS) <= set(GROUPS["experiment"])  # every experiment of the study has its config


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_experiment_builds_its_tasks_at_tiny_scale(tmp_path, experiment):
    """Each experiment's tasks, from its composed tiny config (no data, no subprocess): the loss
    terms its objectives return and the weighted totals, against the YAML's weights."""
    from walt.models.tokenizer import tokenizer_spec
    from walt.stages.planner import build_planner
    from walt.stages.tokenizer import build_task
    from walt.stages.world_model import model_config
    from walt.tasks.world_model import WorldModelPretraining

    cfg = _compose(tmp_path, [f"experiment={experiment}", "scale=tiny"])
    batch = _batch(channels=16)
    wm = WorldModelPretraining(model=model_config(cfg), pos_weight=cfg.world_model.pos_weight, optim={})
    assert wm.net.cfg.in_channels == 15 and wm.net.cfg.raster == cfg.world_model.grid.size
    stage1, stage2 = TERMS[experiment]
    tok_cfg = None
    if stage1 is not None:
        task = build_task(cfg, (64, 16))
        terms, _ = task.objective(task.tokenizer, batch, epoch=0, step=0)
        assert set(terms.losses) == stage1 and torch.isfinite(terms.total)
        t = cfg.tokenizer
        want = t.lambda_rec * terms.losses["rec"]
        if experiment == "walt":
            want = want + t.terms.align.lambda_align * terms.losses["align"]
            assert t.terms.align.lambda_align == 0.1  # the paper's
        if "sigreg" in stage1:
            j = t.terms.jepa
            sigreg = j.lambda_sigreg * j.sigreg_reference_batch / t.train.batch_size
            want = want + j.lambda_pred * terms.losses["jepa_pred"] + sigreg * terms.losses["sigreg"]
        torch.testing.assert_close(terms.total, want)
        assert type(task).__name__ == t.task.rsplit(".", 1)[-1]
        tok_cfg = tokenizer_spec(task.tokenizer)
    repa = OmegaConf.select(cfg, "planner.repa")
    uses_tokenizer = cfg.planner.target == "latent" or repa is not None
    planner = build_planner(cfg, 16, (8, 8), tok_cfg if uses_tokenizer else None)
    assert type(planner).__name__ == ("REPATrajPlanner" if experiment == "repa" else "LatentPlanner")
    terms = planner.objective(planner.net, planner.target, batch, 0)
    assert set(terms.losses) == stage2
    want = terms.losses["flow"] + (repa.weight * terms.losses["repa"] if "repa" in stage2 else 0)
    torch.testing.assert_close(terms.total, want)
    assert planner.target.kind == cfg.planner.target and planner.net.cfg.hidden == cfg.planner.model.hidden


def _target_defaults(section) -> dict:
    """The defaults the code has for the keys a ``_target_`` config sets."""
    import dataclasses

    from walt.models.planner import PlannerConfig, TrajDiT
    from walt.models.tokenizer import TokenizerConfig, TrajectoryTokenizer
    from walt.world_model.model import BevWorldModel, WorldModelConfig

    config_class = {TrajDiT: PlannerConfig, TrajectoryTokenizer: TokenizerConfig, BevWorldModel: WorldModelConfig}
    cls = hydra.utils.get_class(section._target_)
    fields = {f.name: f.default for f in dataclasses.fields(config_class[cls])}
    return {k: fields[k] for k in section if k != "_target_"}


def test_code_defaults_are_the_yaml_defaults(tmp_path):
    """The networks' and the loss terms' config classes have the YAML's defaults (at the default scale)."""
    import dataclasses

    from walt.models.alignment import AlignmentConfig
    from walt.models.jepa import JEPATrajConfig, PredictorConfig
    from walt.models.repa import REPAConfig

    cfg = _compose(tmp_path)
    for name in ("tokenizer.model", "planner.model", "world_model.model"):
        section = OmegaConf.select(cfg, name)
        yaml = {k: (tuple(v) if isinstance(v, list) else v) for k, v in OmegaConf.to_container(section).items()}
        for key, default in _target_defaults(section).items():
            assert yaml[key] == default, f"{name}.{key}: YAML {yaml[key]!r}, code {default!r}"
    sections = {
        ("walt", "tokenizer.terms.align"): AlignmentConfig(),
        ("jepa", "tokenizer.terms.jepa"): JEPATrajConfig(),
        ("jepa", "tokenizer.terms.jepa.predictor"): PredictorConfig(),
        ("repa", "planner.repa"): REPAConfig(),
    }
    for (experiment, name), code in sections.items():
        yaml = OmegaConf.to_container(
            OmegaConf.select(_compose(tmp_path, [f"experiment={experiment}"]), name), resolve=True
        )
        for f in dataclasses.fields(code):
            value = getattr(code, f.name)
            if not dataclasses.is_dataclass(value):
                assert yaml[f.name] == value, f"{name}.{f.name}: YAML {yaml[f.name]!r}, code {value!r}"


@pytest.mark.parametrize("key", ["trainer.max_epochs=1", "data.batch_size=8"])
def test_epochs_and_batch_sizes_have_one_place(tmp_path, key):
    """Epochs and batch sizes are each stage's (<stage>.train.*): the old global keys are refused."""
    with pytest.raises(hydra.errors.ConfigCompositionException):
        _compose(tmp_path, [key])


@pytest.mark.parametrize("scale", sorted(GROUPS["scale"]))
def test_the_world_models_shape_is_derived_from_the_rasteriser(tmp_path, scale):
    from walt.stages.world_model import model_config
    from walt.world_model.bev import CHANNELS, DYNAMIC, FUTURE

    cfg = _compose(tmp_path, [f"scale={scale}"])
    m = model_config(cfg)
    assert (m["in_channels"], m["out_channels"], m["raster"]) == (
        len(CHANNELS),
        len(DYNAMIC) * FUTURE,
        cfg.world_model.grid.size,
    )
    assert not {"in_channels", "out_channels", "raster"} & set(cfg.world_model.model)


@pytest.mark.parametrize(
    "overrides",
    [[f"experiment={e}", "scale=tiny"] for e in EXPERIMENTS]
    + [[f"experiment={e}", f"scale={s}"] for e in ("walt", "repa") for s in GROUPS["scale"] if s != "tiny"],
)
def test_the_shipped_configs_pass_the_start_up_checks(tmp_path, overrides):
    from walt.stages.preflight import check

    check(_compose(tmp_path, overrides))


# (experiment, a bad override, what else the message says besides the key)
BAD = [
    ("walt", "planner.train.epochs=two", "expected an integer >= 1"),
    ("walt", "tokenizer.train.epochs=-1", "must be >= 1"),
    ("walt", "world_model.train.batch_size=0", "must be >= 1"),
    ("walt", "planner.model.hidden=abc", "expected an integer >= 1"),
    ("walt", "tokenizer.model.num_tokens=0", "must be >= 1"),
    ("walt", "planner.model.mlp_ratio=x", "expected a number"),
    ("walt", "planner.model.qkv_bias=3", "expected true or false"),
    ("walt", "planner.model.cond_pool=[4,0]", "expected a list of positive integers"),
    ("walt", "planner.model.cond_pool=[4]", "expected 2 positive integers"),
    ("walt", "eval.workers=-2", "must be >= 0"),
    ("walt", "seed=1.5", "expected an integer >= 0"),
    ("walt", "planner.flow.steps=0", "must be >= 1"),
    ("walt", "tokenizer.terms.align.lambda_align=abc", "expected a number"),
    ("walt", "tokenizer.terms.align.init_temperature=0", "must be > 0"),
    ("walt", "tokenizer.terms.align.max_scale=0.5", "must be >= 1"),
    ("walt", "tokenizer.terms.align.hidden=0", "must be >= 1"),
    ("walt", "tokenizer.terms.align.scale_reach=2", "in (0, 1]"),
    ("repa", "planner.repa.weight=0", "must be > 0"),
    ("jepa", "tokenizer.terms.jepa.slices=0", "must be >= 1"),
    ("jepa", "tokenizer.terms.jepa.knots=16", "Simpson's rule needs an odd number"),
    ("jepa", "tokenizer.terms.jepa.t_max=0", "must be > 0"),
    ("jepa", "tokenizer.terms.jepa.predictor.heads=3", "not divisible by its 3 heads"),
    ("walt", "planner.optim.lr=0", "must be > 0"),
    ("walt", "tokenizer.optim.warmup_steps=-5", "must be >= 0"),
    ("walt", "planner.optim.schedule=linear", "expected one of constant, cosine"),
    ("walt", "planner.optim.betas=[0.9,1.5]", "expected two numbers in [0, 1)"),
    ("walt", "planner.optim.floor=5", "fraction of the peak"),
    ("walt", "planner.optim.decay_vectors=no", "expected true or false"),
    ("walt", "planner.compile=yes", "expected true or false"),
    ("walt", "tokens.dtype=int8", "expected one of float16, float32"),
    ("walt", "tokens.pool=max", "expected null, mean or avg<h>x<w>"),
    ("walt", "tokens.shard_rows=0", "must be >= 1"),  # the writer used to loop forever
    ("walt", "tokens.rebuild=yes", "expected true or false"),
    ("walt", "world_model.pos_weight=0", "must be > 0"),
    ("walt", "world_model.grid.resolution=-1", "must be > 0"),
    ("walt", "world_model.grid.size=100", "raster 100 must be grid 8"),
    ("walt", "world_model.model.width=12", "width 12"),
    ("walt", "world_model.model.heads=3", "not divisible by 3 heads"),
    ("walt", "tokenizer.model.heads=3", "hidden 32 is not divisible by 3 heads"),
    ("walt", "tokenizer.model.p_sem=2", "p_sem must be in [0, 1]"),
    ("walt", "tokenizer.model.num_poses=6", "the data's planned poses"),
    ("walt", "tokenizer.rec_loss=metres", "expected one of paper, normalized"),
    ("walt", "planner.model.heads=3", "must split into 3 heads of even size"),
    ("walt", "planner.model.rope_theta=-1", "must be > 0"),
    ("walt", "planner.model.ego_channels=5", "expected one of 0, 8"),
    ("walt", "planner.flow.sample_seed=abc", "expected an integer >= 0"),
    ("walt", "data.seed=3", "differs from seed=0: data.seed follows seed"),
    ("walt", "data.eval_batch_size=0", "must be >= 1"),
    ("walt", "data.num_future_frames=4", "must be >= 8"),
    ("walt", "data.strict=maybe", "expected true or false"),
    ("walt", "world.kind=foo", "expected one of embedded, navsim"),
    ("walt", "world.seed=-1", "must be >= 0"),
    ("walt", "world.logs.train=abc", "must be an integer >= 0"),
    ("walt", "plan.split=navtest", "is not a configured split (data.splits has train, val, test)"),
    ("walt", "plan.noise=gaussian", "expected one of scene, log, zero"),
    ("walt", "eval.split=train", "the embedded world has metric caches for val and test only"),
    ("walt", "eval.baselines=[human,oracle]", "are not baselines"),
    ("walt", "plan.export.version=v9", "expected one of v1, v2"),
    ("walt", "eval.version=v3", "expected one of v1, v2, both"),
    ("walt", "~logger", "callbacks.lr_monitor needs a logger"),
    ("walt", "+tokenizer.lamda_align=0.1", "did you mean"),
    ("walt", "+trainer.fast_dev_run=true", "changes what a stage trains"),
    ("walt", "+trainer.max_epochs=1", "changes what a stage trains"),
    ("walt", "+planner.train.lr=1", "not a setting"),
]


@pytest.mark.parametrize(("experiment", "override", "message"), BAD, ids=[b[1] for b in BAD])
def test_bad_values_fail_at_start_up_naming_the_key(tmp_path, experiment, override, message):
    """Each bad value composed: one line that names the key and what is wrong, before any stage runs."""
    from walt.stages.preflight import ConfigError, check

    key = override.lstrip("+~").split("=")[0]
    with pytest.raises(ConfigError) as err:
        check(_compose(tmp_path, ["scale=tiny", f"experiment={experiment}", override]))
    text = str(err.value)
    assert "\n" not in text and key.split(".")[-1] in text and message in text, text


@pytest.mark.parametrize("override", ["data.num_future_frames=12", "planner.model.ego_channels=0"])
def test_values_that_differ_but_work_pass(tmp_path, override):
    from walt.stages.preflight import check

    check(_compose(tmp_path, ["scale=tiny", "experiment=walt", override]))


@pytest.mark.parametrize("override", ["data.num_future_frames=12", "data.num_history_frames=3"])
def test_jepa_traj_needs_its_fourteen_poses(tmp_path, override):
    from walt.stages.preflight import ConfigError, check

    for experiment in ("jepa", "repa"):  # repa's teacher is jepa's tokenizer
        with pytest.raises(ConfigError, match="JEPA-Traj needs 4 history and 10 future frames"):
            check(_compose(tmp_path, ["scale=tiny", f"experiment={experiment}", override]))


def test_an_existing_external_store_must_be_the_named_world_models(tmp_path):
    import json

    from walt.stages.preflight import ConfigError, check

    store = tmp_path / "store"
    store.mkdir()
    (store / "manifest.json").write_text(json.dumps({"world_model": {"name": "eponav2", "config_hash": "c1"}}))
    external = ["world_model=external", f"world_model.store={store}", "world_model.config_hash=c1"]
    base = ["data=navsim", "experiment=raw", "planner.model.cond_pool=null", "planner.model.cond_pos=false"]
    check(_compose(tmp_path, [*base, *external, "world_model.name=eponav2"]))
    with pytest.raises(
        ConfigError, match="world_model.name='mine', but the store .* holds the tokens of world model 'eponav2'"
    ):
        check(_compose(tmp_path, [*base, *external, "world_model.name=mine"]))


def test_navsim_logs_take_the_external_world_models_token_store(tmp_path):
    from walt.stages.preflight import ConfigError, check

    store = f"world_model.store={tmp_path}/s"
    external = ["world_model=external", "world_model.name=mine", store, "world_model.config_hash=v1"]
    cfg = _compose(tmp_path, ["data=navsim", "experiment=walt", *external, "world_model.grid=[8,8]"])
    assert (cfg.data.token_store, cfg.data.token_store_hash) == (f"{tmp_path}/s", "v1")
    check(cfg)
    # the planner pools the token grid: tokens without one fail here, not when Stage 2 starts
    with pytest.raises(ConfigError, match="have no grid.*world_model.grid"):
        check(_compose(tmp_path, ["data=navsim", "experiment=walt", *external]))
    check(
        _compose(
            tmp_path,
            [
                "data=navsim",
                "experiment=walt",
                *external,
                "planner.model.cond_pool=null",
                "planner.model.cond_pos=false",
            ],
        )
    )
    with pytest.raises(ConfigError, match=r"cond_pool=\[3, 3\] does not divide the world model's 8 x 8"):
        check(
            _compose(
                tmp_path,
                [
                    "data=navsim",
                    "experiment=walt",
                    *external,
                    "world_model.grid=[8,8]",
                    "planner.model.cond_pool=[3,3]",
                ],
            )
        )
    check(_compose(tmp_path, ["data=navsim", "stage=data"]))  # the index and summary need no tokens
    with pytest.raises(ConfigError, match="stage tokenizer needs world-model tokens.*world_model=external"):
        check(_compose(tmp_path, ["data=navsim", "experiment=walt"]))
    with pytest.raises(ConfigError, match="stage planner needs world-model tokens"):
        check(_compose(tmp_path, ["data=navsim", "experiment=raw", "stage=planner"]))


# ------------------------------------------------------------------------------- one source of defaults


def _leaves(node, prefix=""):
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _leaves(value, f"{prefix}{key}.")
    else:
        yield prefix.rstrip("."), node


def _preset_files():
    """(file, the config it changes, its package): every scale preset and every objective's scale preset."""
    for path in sorted((CONF / "scale").glob("*.yaml")):
        yield path, [], ""
    for section in ("world", "world_model"):  # the embedded world's and world model's own presets
        for path in sorted((CONF / section / "scale").glob("*.yaml")):
            yield path, [], f"{section}."
    for stage in ("tokenizer", "planner"):
        for path in sorted((CONF / stage / "objective" / "scale").glob("*.yaml")):
            objective = path.stem.rsplit("_", 1)[0]
            yield path, [f"{stage}/objective={objective}"], f"{stage}."


PRESETS = list(_preset_files())


@pytest.mark.parametrize(
    ("path", "select", "package"), PRESETS, ids=[f"{p.parent.parent.name}/{p.stem}" for p, *_ in PRESETS]
)
def test_a_preset_writes_only_what_differs_from_the_component_defaults(tmp_path, path, select, package):
    """A value in a preset that equals the component file's would be written twice: editing the component
    would then silently do nothing at that scale. Every leaf a preset sets must exist there and differ."""
    preset = OmegaConf.to_container(OmegaConf.load(path))
    preset.pop("defaults", None)  # a group's choice (scale=paper: tokenizer/optim=paper), not a setting
    defaults = _compose(tmp_path, [*select, "scale=default"])
    twice = []
    for key, value in _leaves(preset):
        default = OmegaConf.select(defaults, f"{package}{key}", default="<missing>")
        default = OmegaConf.to_container(default) if OmegaConf.is_config(default) else default
        assert default != "<missing>", f"{path.name}: {package}{key} is not a setting of the component files"
        if default == value:
            twice.append(f"{package}{key}={value!r}")
    assert not twice, f"{path.name} restates the component defaults: {twice}"


def test_the_default_scale_is_the_component_files(tmp_path):
    assert OmegaConf.to_container(OmegaConf.load(CONF / "scale" / "default.yaml")) in (None, {})
    for experiment in EXPERIMENTS:
        with_preset = _compose(tmp_path, [f"experiment={experiment}", "scale=default"])
        assert OmegaConf.to_container(with_preset.tokenizer) == OmegaConf.to_container(
            _compose(tmp_path, [f"experiment={experiment}"]).tokenizer
        )


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["experiment=repa", "planner.repa.weight=0"], "planner.repa.weight=0: must be > 0"),
        (["experiment=ae", "+planner.repa={weight:0.3,hidden:8}"], "LatentPlanner takes no planner.repa"),
        (["experiment=repa", "planner.task=walt.tasks.LatentPlanner"], "LatentPlanner takes no planner.repa"),
        (["experiment=ae", "tokenizer.task=walt.tasks.JEPATrajPretraining"], "with a JEPATrajTerm term"),
        (["experiment=ae", "tokenizer.task=walt.tasks.LatentPlanner"], "not a TokenizerTask"),
    ],
)
def test_a_task_and_its_objective_go_together(tmp_path, overrides, message):
    """The task class and the objective's sections are chosen together: a mismatch is refused at start-up
    (not after the world, the world model and Stage 1 have run)."""
    from walt.stages.preflight import ConfigError, check

    with pytest.raises(ConfigError, match=re.escape(message)):
        check(_compose(tmp_path, ["scale=tiny", *overrides]))
