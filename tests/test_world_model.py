"""The BEV rasterizer, the embedded world model, the token store and its DataModule integration."""

from __future__ import annotations

import gzip
import json
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from walt.data.navsim import read_log
from walt.data.navsim.frames import make_frame
from walt.data.token_store import TokenStore, TokenStoreError, TokenStoreWriter, pool_tokens, write_token_store
from walt.world_model.bev import CHANNELS, Grid, MapLayers, Rasterizer
from walt.world_model.bev_cache import BevArrays
from walt.world_model.external import import_navsim_cache, read_feature_file
from walt.world_model.model import BevEncoder, WorldModelConfig, load_encoder

EXE = Path(sys.executable).parent


@pytest.fixture(scope="session")
def pipeline(tmp_path_factory):
    """`walt-train stage=all scale=tiny`: world, data summary, world model and token store."""
    root = tmp_path_factory.mktemp("pipeline")
    out = subprocess.run(
        [
            shutil.which("walt-train") or str(EXE / "walt-train"),
            "stage=all",
            "scale=tiny",
            "world.progress=false",
            "world_model.progress=false",
            "data.progress=false",
        ],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    (run,) = (root / "walt-outputs" / "logs" / "all" / "runs").iterdir()
    record = json.loads((run / "stages.json").read_text())
    return root, record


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
    from walt.tasks.world_model import WorldModelTask

    root, record = pipeline
    bev = next(Path(root / "walt-outputs" / "store" / "bev").glob("*/train_history.npy")).parent
    arrays = BevArrays(bev, "train")
    torch.manual_seed(0)
    model = {"_target_": "walt.world_model.model.BevWorldModel", "width": 8, "d_model": 32, "layers": 1, "heads": 2}
    task = WorldModelTask(model=model, pos_weight=5.0, optim={})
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


# ---------------------------------------------------------------------------------------------- token store


def _rows(n, shape=(4, 3), seed=0):
    rng = np.random.default_rng(seed)
    return [f"tok{i:04d}" for i in range(n)], rng.standard_normal((n, *shape)).astype(np.float32)


def _writer(root, **kw):
    return TokenStoreWriter(root, name="test", config_hash="h1", token_shape=(4, 3), shard_rows=10, **kw)


def test_store_round_trip(tmp_path):
    tokens, values = _rows(35)
    write_token_store(
        tmp_path,
        [(tokens[i : i + 7], values[i : i + 7]) for i in range(0, 35, 7)],
        ["train"],
        name="test",
        config_hash="h1",
        token_shape=(4, 3),
        shard_rows=10,
    )
    store = TokenStore(tmp_path, "h1")
    assert len(store) == 35 and len(store.manifest["shards"]) == 4 and store.token_shape == (4, 3)
    pick = ["tok0031", "tok0002", "tok0019"]
    np.testing.assert_allclose(store.read(store.rows(pick)), values[[31, 2, 19]], rtol=1e-3, atol=1e-3)
    assert store.read(store.rows(pick)).dtype == np.float16
    store.verify()
    with pytest.raises(KeyError, match="scene nope: not in the token store"):
        store.rows(["nope"])
    with pytest.raises(TokenStoreError, match="stale"):
        TokenStore(tmp_path, "other-hash")


def test_interrupted_write_resumes_without_duplicates(tmp_path):
    tokens, values = _rows(35)
    whole = tmp_path / "whole"
    write_token_store(
        whole, [(tokens, values)], ["all"], name="test", config_hash="h1", token_shape=(4, 3), shard_rows=10
    )
    part = tmp_path / "part"
    w = _writer(part)
    w.append(tokens[:23], values[:23])  # two shards of 10 written, 3 rows buffered: then the process dies
    del w
    w = _writer(part)
    assert w.rows_done == 20
    w.append(tokens[20:], values[20:])
    w.close(["all"])
    a, b = TokenStore(whole), TokenStore(part)
    assert a.manifest["tokens"] == b.manifest["tokens"]
    for sa, sb in zip(a.manifest["shards"], b.manifest["shards"], strict=True):
        assert (whole / sa["file"]).read_bytes() == (part / sb["file"]).read_bytes()


def test_corruption_is_detected_and_named(tmp_path):
    tokens, values = _rows(30)
    write_token_store(
        tmp_path, [(tokens, values)], ["all"], name="test", config_hash="h1", token_shape=(4, 3), shard_rows=10
    )
    shard = tmp_path / "tokens-00001.npy"
    data = bytearray(shard.read_bytes())
    data[-5] ^= 0xFF  # same size, different bytes
    shard.write_bytes(bytes(data))
    with pytest.raises(TokenStoreError, match=r"tokens-00001\.npy: checksum mismatch"):
        TokenStore(tmp_path).verify()
    shard.write_bytes(bytes(data[: len(data) // 2]))  # truncated
    with pytest.raises(TokenStoreError, match=r"tokens-00001\.npy"):
        TokenStore(tmp_path)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    manifest["rows"] = 31
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    shard.write_bytes(bytes(data[: len(data) // 2]))
    with pytest.raises(TokenStoreError):
        TokenStore(tmp_path)


def test_bad_rows_are_refused(tmp_path):
    w = _writer(tmp_path)
    with pytest.raises(TokenStoreError, match=r"expected 2 rows of tokens \(4, 3\)"):
        w.append(["a", "b"], np.zeros((2, 5, 3)))
    with pytest.raises(TokenStoreError, match="scene b: non-finite"):
        w.append(["a", "b"], np.stack([np.zeros((4, 3)), np.full((4, 3), np.nan)]))
    w.append(["a"], np.zeros((1, 4, 3)))
    w.append(["a"], np.zeros((1, 4, 3)))
    with pytest.raises(TokenStoreError, match="scene a was written twice"):
        w.close(["all"])


def test_pooled_storage():
    tokens = np.arange(2 * 64 * 3, dtype=np.float32).reshape(2, 64, 3)
    pooled = pool_tokens(tokens, (8, 8), "avg4x4")
    grid = tokens.reshape(2, 8, 8, 3)
    np.testing.assert_allclose(pooled[:, 0], grid[:, 0:2, 0:2].mean(axis=(1, 2)))
    np.testing.assert_allclose(pooled[:, 5], grid[:, 2:4, 2:4].mean(axis=(1, 2)))  # cell (1, 1) of 4 x 4
    assert pool_tokens(tokens, (8, 8), "mean").shape == (2, 1, 3)
    with pytest.raises(TokenStoreError, match="unknown pooling"):
        pool_tokens(tokens, (8, 8), "max")


# ---------------------------------------------------------------------------------------------- external models


def _write_feature(path, obj):
    path.parent.mkdir(parents=True, exist_ok=True)
    with gzip.open(path, "wb", compresslevel=1) as f:
        pickle.dump(obj, f)


def test_navsim_cache_import(tmp_path):
    values = {}
    for log in ("log_a", "log_b"):
        for k in range(3):
            token = f"{log}{k:014d}"
            values[token] = torch.randn(5, 6)
            _write_feature(tmp_path / "cache" / log / token / "wm.gz", {"wm_tokens": values[token], "x": torch.ones(1)})
    import_navsim_cache(
        tmp_path / "cache",
        tmp_path / "store",
        feature="wm",
        key="wm_tokens",
        name="ext",
        config_hash="e1",
        progress=False,
    )
    store = TokenStore(tmp_path / "store", "e1")
    token = "log_b00000000000001"
    np.testing.assert_allclose(store.read(store.rows([token]))[0], values[token].numpy(), atol=2e-3)
    with pytest.raises(TokenStoreError, match="no tensor 'absent'"):
        import_navsim_cache(
            tmp_path / "cache",
            tmp_path / "s2",
            feature="wm",
            key="absent",
            name="ext",
            config_hash="e1",
            progress=False,
        )


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_feature_files_cannot_run_code(tmp_path):
    marker = tmp_path / "pwned"
    _write_feature(tmp_path / "evil.gz", {"wm_tokens": _Evil(marker)})
    with pytest.raises(TokenStoreError, match="unsafe pickle"):
        read_feature_file(tmp_path / "evil.gz")
    assert not marker.exists()


# ---------------------------------------------------------------------------------------------- integration


def test_datamodule_serves_the_stores_tokens(pipeline):
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    from walt._conf import config_dir

    root, record = pipeline
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose("train", overrides=["scale=tiny", f"paths.root={root / 'walt-outputs'}", "data.progress=false"])
    dm = instantiate(cfg.data)
    dm.setup()
    batch = dm.datasets["test"].__getitems__([0, 5, 2])
    store = TokenStore(record["stages"]["tokens"]["path"])
    assert batch["wm_tokens"].shape == (3, 64, 32) and batch["wm_tokens"].dtype == torch.float16
    np.testing.assert_array_equal(batch["wm_tokens"].numpy(), store.read(store.rows(batch["scene_token"])))
    assert cfg.data.token_store_hash == record["stages"]["world_model"]["hash"] == store.config_hash
    stale = instantiate(cfg.data, token_store_hash="0000")
    with pytest.raises(TokenStoreError, match="stale"):
        stale.setup()


def test_walt_cache_verify(pipeline, tmp_path):
    root, record = pipeline
    exe = shutil.which("walt-cache") or str(EXE / "walt-cache")
    copy = tmp_path / "store"
    shutil.copytree(record["stages"]["tokens"]["path"], copy)
    ok = subprocess.run([exe, "verify", str(copy)], capture_output=True, text=True)
    assert ok.returncode == 0 and "every checksum matches" in ok.stdout
    shard = copy / "tokens-00000.npy"
    data = bytearray(shard.read_bytes())
    data[-1] ^= 0x01
    shard.write_bytes(bytes(data))
    bad = subprocess.run([exe, "verify", str(copy)], capture_output=True, text=True)
    assert bad.returncode != 0 and "tokens-00000.npy: checksum mismatch" in bad.stderr


def test_memory_maps_pickle_by_reference(tmp_path):
    """DDP spawn pickles the DataModule: stores must travel as paths, not as copies of their shards."""
    tokens, values = _rows(40)
    write_token_store(tmp_path, [(tokens, values)], ["all"], name="test", config_hash="h1", token_shape=(4, 3))
    store = TokenStore(tmp_path, "h1")
    blob = pickle.dumps(store)
    assert len(blob) < 1000
    again = pickle.loads(blob)
    np.testing.assert_array_equal(again.read(np.array([3, 7])), store.read(np.array([3, 7])))
