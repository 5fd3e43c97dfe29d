"""The token store: round trip, resume, corruption, pooling, external models' features, and the
DataModule serving a store's tokens."""

from __future__ import annotations

import gzip
import json
import os
import pickle
import shutil

import numpy as np
import pytest
import torch

from walt.data.token_store import TokenStore, TokenStoreError, pool_tokens
from walt.data.token_store_writer import TokenStoreWriter, write_token_store
from walt.world_model.external import import_navsim_cache, read_feature_file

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


def test_a_store_is_checked_when_opened_not_only_by_verify(tmp_path):
    """Every corruption that used to train silently is an error naming the file when the store opens."""
    tokens, values = _rows(30)
    write_token_store(
        tmp_path / "ok", [(tokens, values)], ["all"], name="test", config_hash="h1", token_shape=(4, 3), shard_rows=10
    )
    TokenStore(tmp_path / "ok")  # the first open checks every shard and remembers it
    assert set(json.loads((tmp_path / "ok" / "verified.json").read_text())) == {f"tokens-0000{i}.npy" for i in range(3)}

    def damaged(name, damage):
        root = tmp_path / name
        shutil.copytree(tmp_path / "ok", root)
        manifest = json.loads((root / "manifest.json").read_text())
        damage(root, manifest)
        (root / "manifest.json").write_text(json.dumps(manifest))
        return root

    def flip(root, manifest):  # same size, other bytes
        data = bytearray((root / "tokens-00001.npy").read_bytes())
        data[-5] ^= 0xFF
        (root / "tokens-00001.npy").write_bytes(bytes(data))

    def swap_shards(root, manifest):
        a, b = root / "tokens-00000.npy", root / "tokens-00001.npy"
        tmp = root / "x.npy"
        a.rename(tmp), b.rename(a), tmp.rename(b)

    def swap_rows(root, manifest):
        m = manifest["tokens"]
        m["tok0001"], m["tok0002"] = m["tok0002"], m["tok0001"]

    def duplicate_row(root, manifest):
        manifest["tokens"]["tok0003"] = manifest["tokens"]["tok0004"]

    def row_outside(root, manifest):
        manifest["tokens"]["tok0005"] = 10**6

    def negative_row(root, manifest):
        manifest["tokens"]["tok0005"] = -1

    def split_outside(root, manifest):
        manifest["split_rows"] = {"all": [0, 31]}

    cases = {
        "flip": (flip, r"tokens-00001\.npy: checksum mismatch"),
        "swap_shards": (swap_shards, r"tokens-0000[01]\.npy: checksum mismatch"),
        "swap_rows": (swap_rows, "the row map is not the one written"),
        "duplicate_row": (duplicate_row, "row 4 belongs to 2 scenes"),
        "row_outside": (row_outside, "scene tok0005 maps to row 1000000, outside the 30 rows"),
        "negative_row": (negative_row, "scene tok0005 maps to row -1"),
        "split_outside": (split_outside, r"split all spans rows \[0, 31\)"),
    }
    for name, (damage, message) in cases.items():
        root = damaged(name, damage)
        with pytest.raises(TokenStoreError, match=message):
            TokenStore(root)
        assert str(root) in str(pytest.raises(TokenStoreError, TokenStore, root).value)


def test_a_damaged_store_is_repaired_from_its_first_damaged_shard(tmp_path):
    from walt.data.token_store import TokenStoreDamaged
    from walt.data.token_store_writer import clear_store, repair_store

    tokens, values = _rows(35)
    whole, store = tmp_path / "whole", tmp_path / "store"
    for root in (whole, store):
        w = _writer(root)
        w.append(tokens, values)
        w.close(["all"])
    shard = store / "tokens-00002.npy"
    data = bytearray(shard.read_bytes())
    data[-1] ^= 0xFF
    shard.write_bytes(bytes(data))
    with pytest.raises(TokenStoreDamaged, match="tokens-00002.npy: checksum mismatch.*run walt-cache"):
        TokenStore(store, "h1")
    assert repair_store(store) == 20  # shards 0 and 1 are intact and kept; 2 and 3 are encoded again
    assert sorted(p.name for p in store.iterdir()) == ["progress.json", "tokens-00000.npy", "tokens-00001.npy"]
    w = TokenStoreWriter.reopen(store)
    assert w.rows_done == 20
    w.append(tokens[20:], values[20:])
    w.close(["all"])
    a, b = TokenStore(whole, "h1"), TokenStore(store, "h1")
    assert a.manifest == b.manifest  # the same shards, checksums and row map as a store never damaged
    (store / "manifest.json").write_text("{")  # a damaged manifest: every shard intact, a new manifest
    with pytest.raises(TokenStoreDamaged, match="unreadable manifest"):
        TokenStore(store, "h1")
    assert repair_store(store) == 35
    TokenStoreWriter.reopen(store).close(["all"])
    assert TokenStore(store, "h1").manifest == a.manifest
    (store / "progress.json").write_text("[")  # nothing says which rows are intact: named, nothing deleted
    files = sorted(p.name for p in store.iterdir())
    with pytest.raises(TokenStoreDamaged, match="cannot be repaired, progress.json is missing or unreadable"):
        repair_store(store)
    assert sorted(p.name for p in store.iterdir()) == files
    (whole / "README").write_text("mine")
    clear_store(whole)  # what tokens.rebuild does: every file a writer writes, and only those
    assert [p.name for p in whole.iterdir()] == ["README"]


def test_a_writer_resuming_over_a_damaged_shard_keeps_the_rows_before_it(tmp_path, caplog):
    tokens, values = _rows(35)
    w = _writer(tmp_path)
    w.append(tokens[:30], values[:30])  # three shards written, then the process dies
    del w
    shard = tmp_path / "tokens-00001.npy"
    shard.write_bytes(shard.read_bytes()[:-8])
    w = _writer(tmp_path)
    assert w.rows_done == 10 and "the 10 rows before it are kept" in caplog.text
    w.append(tokens[10:], values[10:])
    w.close(["all"])
    whole = tmp_path / "whole"
    write_token_store(
        whole, [(tokens, values)], ["all"], name="test", config_hash="h1", token_shape=(4, 3), shard_rows=10
    )
    assert TokenStore(tmp_path, "h1").manifest == TokenStore(whole, "h1").manifest


def test_bad_rows_are_refused(tmp_path):
    with pytest.raises(TokenStoreError, match="a 4 x 4 token grid has 16 cells, but the world model gives 4 tokens"):
        TokenStoreWriter(tmp_path / "g", name="t", config_hash="h", token_shape=(4, 3), grid=(4, 4), pool="avg2x2")
    with pytest.raises(TokenStoreError, match="shard_rows=0, expected at least 1"):
        TokenStoreWriter(tmp_path / "s", name="t", config_hash="h", token_shape=(4, 3), shard_rows=0)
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
    from helpers import run_cli

    copy = tmp_path / "store"
    shutil.copytree(record["stages"]["tokens"]["path"], copy)
    ok = run_cli(tmp_path, "walt-cache", "verify", str(copy))
    assert ok.returncode == 0 and "every checksum matches" in ok.stdout
    shard = copy / "tokens-00000.npy"
    data = bytearray(shard.read_bytes())
    data[-1] ^= 0x01
    shard.write_bytes(bytes(data))
    bad = run_cli(tmp_path, "walt-cache", "verify", str(copy))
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
