"""Every shipped config composes, and the data and trainer configs instantiate."""

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import OmegaConf, open_dict

from walt._conf import config_dir

CONF = Path(config_dir())
GROUPS = {d.name: sorted(p.stem for p in d.glob("*.yaml")) for d in CONF.iterdir() if d.is_dir()}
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
    dm = instantiate(cfg.data)
    dm.setup()
    assert set(dm.datasets) == {"train", "test"} and len(dm.datasets["train"]) > 0
    assert dm.batch_size == cfg.data.batch_size and dm.seed == cfg.seed
