"""WaltDataModule batches: keys, shapes, dtypes, world-model tokens, and per-rank batch sizes."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from walt.data import WaltDataModule, collate_scenes
from walt.data.token_store import TokenStoreError
from walt.data.tokens import ArrayTokenSource

from conftest import N_FRAMES, TRAIN_LOGS


@pytest.fixture(scope="module")
def datamodule(split_specs, tmp_path_factory):
    dm = WaltDataModule(split_specs, index_dir=str(tmp_path_factory.mktemp("idx")), batch_size=8, progress=False)
    dm.prepare_data()
    dm.setup()
    return dm


def test_batch_contract(datamodule):
    batch = next(iter(datamodule.train_dataloader()))
    shapes = {
        "trajectory": (8, 8, 3),
        "future": (8, 10, 3),
        "history": (8, 4, 3),
        "ego_status": (8, 8),
        "scene_idx": (8,),
        "log_idx": (8,),
        "behavior": (8,),
        "braking": (8,),
        "curve": (8,),
    }
    dtypes = {
        "trajectory": torch.float32,
        "future": torch.float32,
        "history": torch.float32,
        "ego_status": torch.float32,
        "scene_idx": torch.int64,
        "log_idx": torch.int64,
        "behavior": torch.int64,
        "braking": torch.bool,
        "curve": torch.bool,
    }
    assert set(batch) == {"scene_token", "log_name", *shapes}
    for key, shape in shapes.items():
        assert tuple(batch[key].shape) == shape and batch[key].dtype == dtypes[key], key
    tokens = batch["scene_token"]
    assert isinstance(tokens, list) and len(tokens) == 8 and isinstance(tokens[0], str)
    assert set(batch["log_name"]) <= set(TRAIN_LOGS)
    assert torch.all(batch["history"][:, -1] == 0)
    names = [e.name for e in datamodule.datasets["train"].index.logs]
    assert [names[i] for i in batch["log_idx"]] == batch["log_name"]
    assert set(batch["behavior"].tolist()) <= set(range(-1, 6))


def test_samples_match_batches_and_the_index(datamodule):
    ds = datamodule.datasets["val"]
    rows = [5, 0, 17]
    batch = ds.__getitems__(rows)
    stacked = collate_scenes([ds[i] for i in rows])
    assert batch.keys() == stacked.keys()
    for key, value in batch.items():
        if isinstance(value, torch.Tensor):
            torch.testing.assert_close(value, stacked[key], rtol=0, atol=0)
        else:
            assert value == stacked[key]
    assert batch["scene_idx"].tolist() == rows
    assert batch["scene_token"] == ds.index.tokens[rows].tolist()
    np.testing.assert_array_equal(batch["trajectory"].numpy(), ds.index.arrays["trajectory"][rows])
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_sizes_and_loaders(datamodule):
    per_log = N_FRAMES - 14 + 1  # frame_interval = 1
    assert len(datamodule.datasets["train"]) == len(TRAIN_LOGS) * per_log
    assert len(datamodule.train_dataloader()) == len(TRAIN_LOGS) * per_log // 8
    val = list(datamodule.val_dataloader())
    assert sum(len(b["scene_token"]) for b in val) == len(datamodule.datasets["val"])  # nothing dropped in eval
    seen = torch.cat([b["scene_idx"] for b in val])
    assert seen.tolist() == list(range(len(datamodule.datasets["val"])))


def test_world_model_tokens(split_specs, datamodule):
    tokens = np.concatenate([datamodule.datasets[s].index.tokens for s in ("train", "val", "test")])
    values = np.random.default_rng(0).standard_normal((len(tokens), 6, 4)).astype(np.float16)
    source = ArrayTokenSource(tokens[::-1], values[::-1])
    dm = WaltDataModule(split_specs, batch_size=4, token_source=source, progress=False)
    dm.setup()
    batch = dm.datasets["test"].__getitems__([0, 3])
    want = np.stack([values[np.flatnonzero(tokens == t)[0]] for t in batch["scene_token"]])
    assert batch["wm_tokens"].shape == (2, 6, 4) and batch["wm_tokens"].dtype == torch.float16
    np.testing.assert_array_equal(batch["wm_tokens"].numpy(), want)
    partial = ArrayTokenSource(tokens[:-3], values[:-3])  # the last three test scenes have no tokens
    n_test = len(datamodule.datasets["test"])
    with pytest.raises(TokenStoreError, match=f"3 of the {n_test} test scenes have no world-model tokens") as err:
        WaltDataModule(split_specs, token_source=partial, progress=False).setup()
    assert f"e.g. {', '.join(tokens[-3:])})" in str(err.value)


def test_global_batch_is_split_across_ranks(split_specs, datamodule):
    datamodule.trainer = SimpleNamespace(world_size=2, global_rank=1)
    try:
        loader = datamodule.train_dataloader()
        assert loader.batch_size == 4 and loader.sampler.rank == 1 and loader.sampler.num_replicas == 2
        datamodule.batch_size = 7
        with pytest.raises(ValueError, match="batch_size=7 is not divisible by the 2 ranks"):
            datamodule.train_dataloader()
    finally:
        datamodule.trainer = None
        datamodule.batch_size = 8


def test_workers_serve_the_same_batches(split_specs, datamodule):
    dm = WaltDataModule(split_specs, batch_size=8, num_workers=2, progress=False)
    dm.setup()
    a = [b["scene_idx"] for b in datamodule.train_dataloader()]
    b = [b["scene_idx"] for b in dm.train_dataloader()]
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
