"""Splits are whole logs: token lists map to their logs, and overlapping splits are refused."""

import pytest

from walt.data import WaltDataModule
from walt.data.index import SceneFilter
from walt.data.navsim import ReadPolicy, write_log
from walt.data.splits import SplitSpec, build_split, check_disjoint, load_names

from conftest import TRAIN_LOGS, VAL_LOGS
from helpers import straight_frames


def _split(name, spec):
    return build_split(name, SplitSpec(**spec), SceneFilter(), ReadPolicy(), None, progress=False)


def test_overlapping_logs_are_refused(split_specs):
    trainval = split_specs["train"]["logs_dir"]
    dm = WaltDataModule(
        {"train": {"logs_dir": trainval}, "val": {"logs_dir": trainval, "logs": VAL_LOGS}}, progress=False
    )
    with pytest.raises(ValueError, match=r"splits 'train' and 'val' share 2 log\(s\).*val_00"):
        dm.setup()


def test_disjoint_splits_pass(split_specs):
    dm = WaltDataModule(split_specs, progress=False)
    dm.setup()
    assert dm.splits["train"].log_names == TRAIN_LOGS and dm.splits["val"].log_names == VAL_LOGS


def test_tokens_define_the_logs_of_a_split(split_specs):
    trainval = split_specs["train"]["logs_dir"]
    full = _split("train", {"logs_dir": trainval})
    pairs = zip(full.index.tokens, full.index.log_names, strict=True)
    picked = [t for t, log in pairs if log in ("train_01", "val_00")]
    by_tokens = _split("train", {"logs_dir": trainval, "tokens": picked[::3]})
    assert by_tokens.log_names == ["train_01", "val_00"] and len(by_tokens.index) == len(picked[::3])
    assert list(by_tokens.index.tokens) == picked[::3]  # stable order: by log, then time
    others = _split("val", {"logs_dir": trainval, "logs": ["train_02", "train_03"]})
    check_disjoint({"train": by_tokens, "val": others})
    clash = _split("val", {"logs_dir": trainval, "logs": ["val_00"]})
    with pytest.raises(ValueError, match="share 1 log"):
        check_disjoint({"train": by_tokens, "val": clash})


def test_unknown_tokens_and_logs_are_named(split_specs):
    trainval = split_specs["train"]["logs_dir"]
    with pytest.raises(ValueError, match="1 token.*deadbeef"):
        _split("train", {"logs_dir": trainval, "tokens": ["deadbeef"]})
    with pytest.raises(FileNotFoundError, match="not in .*trainval, e.g. nope"):
        _split("train", {"logs_dir": trainval, "logs": ["train_00", "nope"]})
    with pytest.raises(FileNotFoundError, match="does not exist"):
        _split("train", {"logs_dir": trainval + "_missing"})


def test_name_lists_from_files(tmp_path):
    (tmp_path / "logs.txt").write_text("# held-out logs\na\n\nb  # second\n")
    assert load_names(str(tmp_path / "logs.txt"), "log_names") == ["a", "b"]
    (tmp_path / "navtrain.yaml").write_text("log_names: [a, b]\ntokens:\n  - t1\n  - t2\nnum_history_frames: 4\n")
    assert load_names(str(tmp_path / "navtrain.yaml"), "tokens") == ["t1", "t2"]
    assert load_names(str(tmp_path / "navtrain.yaml"), "log_names") == ["a", "b"]
    (tmp_path / "t.json").write_text('["x", "y"]')
    assert load_names(str(tmp_path / "t.json"), "tokens") == ["x", "y"]
    with pytest.raises(ValueError, match="no 'tokens' key"):
        (tmp_path / "bad.yaml").write_text("foo: 1\n")
        load_names(str(tmp_path / "bad.yaml"), "tokens")


def test_unknown_split_names_are_refused(split_specs):
    with pytest.raises(ValueError, match="unknown split"):
        WaltDataModule({"training": split_specs["train"]})


def test_evaluation_splits_use_every_window(split_specs):
    with pytest.raises(ValueError, match="split 'test' must be cut with frame_interval=1"):
        WaltDataModule({**split_specs, "test": {**split_specs["test"], "frame_interval": 5}})
    dm = WaltDataModule({**split_specs, "train": {**split_specs["train"], "frame_interval": 14}}, progress=False)
    dm.setup()
    assert len(dm.datasets["train"]) == 6 * 2  # 40 frames: windows at 0 and 14


def test_problems_are_logged_when_a_split_is_built(tmp_path, caplog):
    (tmp_path / "logs").mkdir()
    write_log(tmp_path / "logs" / "short.pkl", straight_frames(8, log_name="short"))
    write_log(tmp_path / "logs" / "ok.pkl", straight_frames(20, log_name="ok"))
    split = _split("test", {"logs_dir": str(tmp_path / "logs")})
    assert split.log_names == ["ok", "short"] and len(split.index) == 7
    assert "split 'test': 1 short log(s) without scenes" in caplog.text


def test_a_split_can_cut_its_own_number_of_future_frames(split_specs):
    test = split_specs["test"]
    ten, eight = _split("test", test), _split("test", test | {"num_future_frames": 8})
    logs = len(ten.log_names)  # a 40-frame log: 40 - 14 + 1 windows of 4 + 10 frames, 2 more of 4 + 8
    assert len(ten.index) == logs * 27 and len(eight.index) == logs * 29
    assert set(ten.index.tokens) < set(eight.index.tokens) and eight.index.arrays["future"].shape[1] == 8
    dm = WaltDataModule(split_specs | {"test": test | {"num_future_frames": 8}}, progress=False)
    dm.setup()  # the other splits keep the data module's 10
    assert dm.dataset("train").index.arrays["future"].shape[1] == 10 and len(dm.dataset("test")) == logs * 29
