"""The BEV rasterizer and the embedded world model (the token store: ``test_token_store.py``)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from walt.data.navsim import read_log
from walt.data.navsim.frames import make_frame
from walt.world_model.bev import CHANNELS, Grid, MapLayers, Rasterizer
from walt.world_model.bev_cache import BevArrays
from walt.world_model.model import BevEncoder, WorldModelConfig, load_encoder

EXE = Path(sys.executable).parent


# ---------------------------------------------------------------------------------------------- rasterizer


def _frame(pose, boxes=(), lights=()):
    boxes = np.array(boxes, dtype=float).reshape(-1, 7)
    anns = {
        "gt_boxes": boxes,
        "gt_names": np.array(["vehicle"] * len(boxes)),
        "gt_velocity_3d": np.zeros((len(boxes), 3)),
        "instance_tokens": [],
        "track_tokens": [],
    }
    return make_frame(
        token="t",
        timestamp=0,
        log_name="l",
        pose=np.array(pose),
        dynamics=np.zeros(4),
        roadblock_ids=["1"],
        anns=anns,
        traffic_lights=list(lights),
    )


@pytest.mark.parametrize("pose", [(0.0, 0.0, 0.0), (250.0, -40.0, 2.0)])
def test_a_box_lights_the_expected_pixels(pose):
    zone = np.array([[20.0, -2.0], [23.0, -2.0], [23.0, 2.0], [20.0, 2.0]])  # a stop zone 20-23 m ahead
    c, s = np.cos(pose[2]), np.sin(pose[2])
    to_global = lambda p: np.asarray(pose[:2]) + p @ np.array([[c, -s], [s, c]]).T  # noqa: E731
    layers = MapLayers([], [], {7: to_global(zone)})
    raster = Rasterizer(layers, Grid(size=64, resolution=1.0, x_min=-16.0))
    box = [10.0, -4.0, 0.8, 4.0, 2.0, 1.6, 0.0]  # centre 10 m ahead, 4 m right; 4 m x 2 m
    frames = [_frame(pose, [box], [(7, True)])] * 4
    bev = raster.history(frames, 3)
    assert bev.shape == (len(CHANNELS), 64, 64)
    vehicles = bev[CHANNELS.index("vehicles_t0")]
    rows, cols = np.nonzero(vehicles)
    # x in [8, 12] -> rows (48 - x) in [36, 40]; y in [-5, -3] -> cols (32 - y) in [35, 37]
    assert rows.min() >= 36 and rows.max() <= 40 and cols.min() >= 35 and cols.max() <= 37
    assert vehicles[37:40, 35:37].all()
    ego = bev[CHANNELS.index("ego_t0")]
    rows, cols = np.nonzero(ego)
    # the Pacifica footprint: x in [-1.13, 4.05], y in [-1.15, 1.15]
    assert rows.min() >= 43 and rows.max() <= 49 and cols.min() >= 30 and cols.max() <= 34
    red = bev[CHANNELS.index("red_lights_t0")]
    assert red[25:28, 30:34].all() and red.sum() <= 4 * 5
    assert bev[CHANNELS.index("drivable")].sum() == 0


def test_no_leak_perturbing_the_future_leaves_tokens_identical(pipeline):
    root, record = pipeline
    world = Path(record["stages"]["world"]["path"])
    log = sorted((world / "navsim_logs" / "val").glob("*.pkl"))[0]
    frames = read_log(log)
    layers = MapLayers.load(world / "maps" / f"{log.stem}.json")
    raster = Rasterizer(layers)
    current = 3
    before = raster.history(frames, current)
    perturbed = [dict(f) for f in frames]
    rng = np.random.default_rng(0)
    for k in range(current + 1, current + 11):  # frames 4 ... 13 of the scene
        f = perturbed[k]
        f["ego2global_translation"] = f["ego2global_translation"] + rng.normal(0, 5, 3)
        f["anns"] = {**f["anns"], "gt_boxes": f["anns"]["gt_boxes"] + rng.normal(0, 3, f["anns"]["gt_boxes"].shape)}
        f["traffic_lights"] = [(lane, not red) for lane, red in f["traffic_lights"]]
    after = raster.history(perturbed, current)
    np.testing.assert_array_equal(before, after)
    encoder = load_encoder(Path(record["stages"]["world_model"]["path"]) / "encoder.pt")
    with torch.no_grad():
        a = encoder(torch.from_numpy(before[None].astype(np.float32)))
        b = encoder(torch.from_numpy(after[None].astype(np.float32)))
    assert torch.equal(a, b)
    assert not np.array_equal(raster.future(frames, current), raster.future(perturbed, current))


# ---------------------------------------------------------------------------------------------- world model


def test_world_model_loss_decreases_on_the_tiny_preset(pipeline):
    from walt.tasks.world_model import WorldModelPretraining

    root, record = pipeline
    bev = next(Path(root / "walt-outputs" / "store" / "bev").glob("*/train_history.npy")).parent
    arrays = BevArrays(bev, "train")
    torch.manual_seed(0)
    model = {"_target_": "walt.world_model.model.BevWorldModel", "width": 8, "d_model": 32, "layers": 1, "heads": 2}
    task = WorldModelPretraining(model=model, pos_weight=5.0, optim={})
    batch = {
        "bev": torch.from_numpy(BevArrays.unpack(arrays.history[:16])),
        "future": torch.from_numpy(BevArrays.unpack(arrays.future[:16])),
    }
    opt = torch.optim.AdamW(task.parameters(), lr=3e-3)
    losses = []
    for _ in range(25):
        loss, _ = task._loss(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.5 * losses[0]
    metrics = json.loads((Path(record["stages"]["world_model"]["path"]) / "metrics.json").read_text())
    assert metrics["best_val_loss"] > 0 and metrics["train_scenes"] == 12 * 6


def test_encoder_token_grid_follows_the_raster():
    torch.manual_seed(0)
    cfg = WorldModelConfig(width=4, d_model=16, layers=1, heads=2)
    enc = BevEncoder(cfg).eval()
    x = torch.zeros(1, cfg.in_channels, 64, 64)
    x[0, :, 40:48, 8:16] = 1.0  # raster cell (row 5, col 1) of the 8 x 8 grid
    with torch.no_grad():
        tokens = enc(x)
        fmap = enc.proj(enc.convs(x))  # (1, D, 8, 8): one cell per 8 x 8 raster pixels
        flat = fmap.flatten(2).transpose(1, 2)  # how forward() orders the tokens before the transformer
    assert tokens.shape == (1, 64, 16) and fmap.shape[-2:] == (8, 8)
    # token i is grid cell (i // 8, i % 8): row-major over the raster
    assert torch.equal(flat[0, 5 * 8 + 1], fmap[0, :, 5, 1]) and torch.equal(flat[0, 8 * 2 + 7], fmap[0, :, 2, 7])
    with pytest.raises(ValueError, match="power of two"):
        WorldModelConfig(raster=60)


# ---------------------------------------------------------------------------------------------- privileged


def test_privileged_channels_are_the_other_vehicles_and_the_lights_frame_by_frame():
    from walt.world_model.bev import DYNAMIC, FUTURE, input_channels, privileged_channels

    # the future raster is frame-major over (vehicles, ego, red_lights): channel = 3 * frame + layer
    assert DYNAMIC == ("vehicles", "ego", "red_lights") and FUTURE == 4
    assert privileged_channels(["vehicles", "red_lights"]) == [0, 2, 3, 5, 6, 8, 9, 11]
    assert privileged_channels(["red_lights"]) == [2, 5, 8, 11]
    assert input_channels() == len(CHANNELS) == 15 and input_channels(["vehicles", "red_lights"]) == 23
    with pytest.raises(ValueError, match="the ego's future is what the planner predicts"):
        privileged_channels(["ego"])


def test_a_privileged_world_model_sees_the_future_of_the_others_not_the_egos(pipeline):
    """world_model=privileged: its own BEV entry (with the test split's future), an encoder of 23 input
    channels whose extra ones are exactly the rasteriser's future vehicles and red lights, tokens of
    every split; the default world model's BEV entry and key are untouched."""
    from hydra import compose, initialize_config_dir

    from walt._conf import config_dir
    from walt.stages.tokens import tokens_entry
    from walt.stages.world_model import bev_entry, world_model_entry
    from walt.world_model.bev import DYNAMIC, FUTURE

    from helpers import walt_train

    root, record = pipeline
    walt_train(root, "world_model=privileged")
    store = str(root / "walt-outputs" / "store")
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        base = compose("train", overrides=["scale=tiny", f"paths.store={store}"])
        cfg = compose("train", overrides=["scale=tiny", "world_model=privileged", f"paths.store={store}"])
    default_bev, bev = bev_entry(store, base), bev_entry(store, cfg)
    assert "future" not in default_bev.config and bev.config["future"] == ["test", "train", "val"]
    assert not (default_bev.path / "test_future.npy").exists() and (bev.path / "test_future.npy").is_file()
    assert default_bev.is_complete()  # the pipeline's, which the privileged one did not replace

    encoder = load_encoder(world_model_entry(store, cfg).export)
    assert encoder.cfg.in_channels == 23
    arrays = BevArrays(bev.path, "test")
    world = Path(record["stages"]["world"]["path"])
    log = sorted((world / "navsim_logs" / "test").glob("*.pkl"))[0]
    frames, raster = read_log(log), Rasterizer(MapLayers.load(world / "maps" / f"{log.stem}.json"))
    row = arrays.tokens.index(frames[3]["token"])  # a scene whose current frame is frame 3 of the log
    got = arrays.inputs([row], ("vehicles", "red_lights"))[0]
    future = raster.future(frames, 3).reshape(FUTURE, len(DYNAMIC), 64, 64)
    np.testing.assert_array_equal(got[:15], raster.history(frames, 3))
    np.testing.assert_array_equal(got[15:].reshape(FUTURE, 2, 64, 64), future[:, [0, 2]])
    assert future[:, 1].any()  # the ego's future is drawn in the raster, and not given to the encoder

    tokens = tokens_entry(store, cfg)
    assert tokens.is_complete() and tokens.hash != tokens_entry(store, base).hash
    manifest = json.loads((tokens.path / "manifest.json").read_text())
    assert set(manifest["splits"]) == {"train", "val", "test"}


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("world_model.privileged=[ego]", "expected one of vehicles, red_lights"),
        ("world_model.privileged=[vehicles,vehicles]", "each layer once"),
    ],
)
def test_a_privileged_world_model_never_sees_the_egos_future(tmp_path, override, message):
    from test_configs import _compose
    from walt.stages.preflight import ConfigError, check

    with pytest.raises(ConfigError) as err:
        check(_compose(tmp_path, ["scale=tiny", "experiment=walt", "world_model=privileged", override]))
    text = str(err.value)
    assert "\n" not in text and "privileged" in text and message in text, text
