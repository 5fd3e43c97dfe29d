"""The scene index equals direct scene cutting, is reused from its cache, and refreshes changed logs."""

import os

import numpy as np
import pytest

import walt.data.index as index_mod
from walt.data.behavior import label_behavior
from walt.data.index import SceneFilter, SceneIndex
from walt.data.navsim import LogFormatError, read_log, scenes_from_log, write_log

from helpers import straight_frames, write_toy_logs


@pytest.fixture
def logs(tmp_path):
    return write_toy_logs(tmp_path / "logs", "trainval", ["c_log", "a_log", "b_log"], n_frames=30)


def test_index_equals_scenes_from_log(logs, tmp_path):
    sf = SceneFilter(frame_interval=1)
    index = SceneIndex.build(logs, sf, cache_dir=tmp_path / "idx", progress=False)
    scenes = [s for p in sorted(logs) for s in scenes_from_log(read_log(p), frame_interval=1)]
    assert len(index) == len(scenes) == 3 * 17
    assert [e.name for e in index.logs] == ["a_log", "b_log", "c_log"]  # sorted, whatever the listing order
    assert index.tokens.tolist() == [s.token for s in scenes]
    for key in ("trajectory", "future", "history", "ego_status"):
        np.testing.assert_allclose(index.arrays[key], np.stack([getattr(s, key) for s in scenes]), atol=1e-5)
    np.testing.assert_array_equal(index.log_names, [s.log_name for s in scenes])
    b, brake, curve = label_behavior(index.arrays["history"], index.arrays["trajectory"], index.arrays["ego_status"])
    np.testing.assert_array_equal(index.arrays["behavior"], b)


def test_cache_is_reused_and_refreshed_per_log(logs, tmp_path, monkeypatch):
    calls = []
    real = index_mod._index_log
    monkeypatch.setattr(index_mod, "_index_log", lambda job: calls.append(os.path.basename(job[0])) or real(job))
    cache = tmp_path / "idx"
    first = SceneIndex.build(logs, cache_dir=cache, progress=False)
    assert sorted(calls) == ["a_log.pkl", "b_log.pkl", "c_log.pkl"]
    calls.clear()
    again = SceneIndex.build(logs, cache_dir=cache, progress=False)
    assert calls == [] and again.tokens.tolist() == first.tokens.tolist()
    # rewrite one log: only it is parsed again, and its new scenes replace the old ones
    b_path = next(p for p in logs if p.stem == "b_log")
    write_log(b_path, straight_frames(28, log_name="b_log"))
    os.utime(b_path, ns=(1, 1))
    refreshed = SceneIndex.build(logs, cache_dir=cache, progress=False)
    assert calls == ["b_log.pkl"]
    assert len(refreshed) == 2 * 2 + 2  # frame_interval None: 30 frames -> 2 scenes, 28 -> 2
    np.testing.assert_allclose(refreshed.arrays["trajectory"][2, :, 1], 0.0, atol=1e-9)  # the straight drive


def test_subsets_share_one_cache_file(logs, tmp_path, monkeypatch):
    cache = tmp_path / "idx"
    SceneIndex.build(logs[:1], cache_dir=cache, progress=False)
    SceneIndex.build(logs[1:], cache_dir=cache, progress=False)
    calls = []
    real = index_mod._index_log
    monkeypatch.setattr(index_mod, "_index_log", lambda job: calls.append(job[0]) or real(job))
    assert len(SceneIndex.build(logs, cache_dir=cache, progress=False)) == 6 and calls == []
    assert len(list(cache.iterdir())) == 1


def test_damaged_cache_is_rebuilt(logs, tmp_path, caplog):
    cache = tmp_path / "idx"
    SceneIndex.build(logs, cache_dir=cache, progress=False)
    (cache_file,) = cache.iterdir()
    cache_file.write_bytes(b"garbage")
    assert len(SceneIndex.build(logs, cache_dir=cache, progress=False)) == 6
    assert "unreadable" in caplog.text


def test_parallel_build_equals_serial(logs, tmp_path):
    serial = SceneIndex.build(logs, progress=False)
    parallel = SceneIndex.build(logs, workers=2, progress=False)
    for key in serial.arrays:
        np.testing.assert_array_equal(serial.arrays[key], parallel.arrays[key])


def test_select_keeps_order_and_drops_empty_logs(logs):
    index = SceneIndex.build(logs, SceneFilter(frame_interval=1), progress=False)
    sub = index.select(np.array([20, 21, 40]))
    assert [e.name for e in sub.logs] == ["b_log", "c_log"] and sub.log_names.tolist() == ["b_log"] * 2 + ["c_log"]
    assert sub.tokens.tolist() == index.tokens[[20, 21, 40]].tolist()


def test_rewrite_with_restored_mtime_is_detected(logs, tmp_path):
    cache = tmp_path / "idx"
    path = next(p for p in logs if p.stem == "a_log")
    write_log(path, read_log(path))  # as read back (written frames share one camera calibration; read, they do not)
    first = SceneIndex.build(logs, cache_dir=cache, progress=False)
    st = path.stat()
    frames = read_log(path)
    for f in frames:  # same size, new content: shift every pose by 1 m
        f["ego2global_translation"] = f["ego2global_translation"] + np.array([1.0, 0.0, 0.0])
    write_log(path, frames)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))  # what cp -p / rsync -a / tar do
    assert path.stat().st_size == st.st_size and path.stat().st_mtime_ns == st.st_mtime_ns
    again = SceneIndex.build(logs, cache_dir=cache, progress=False)
    np.testing.assert_array_equal(again.arrays["global_pose"][:2, 0], first.arrays["global_pose"][:2, 0] + 1.0)


def test_truncated_cache_is_rebuilt(logs, tmp_path, caplog):
    cache = tmp_path / "idx"
    SceneIndex.build(logs, cache_dir=cache, progress=False)
    (cache_file,) = cache.iterdir()
    cache_file.write_bytes(cache_file.read_bytes()[:200])
    assert len(SceneIndex.build(logs, cache_dir=cache, progress=False)) == 6
    assert "unreadable" in caplog.text


def test_select_needs_increasing_rows(logs):
    index = SceneIndex.build(logs, progress=False)
    with pytest.raises(ValueError, match="increasing rows"):
        index.select(np.array([3, 1]))


def test_values_beyond_float32_are_an_error(tmp_path):
    frames = straight_frames(14, log_name="huge")
    frames[8]["ego2global_translation"] = np.array([1e39, 0.0, 0.0])
    write_log(tmp_path / "huge.pkl", frames)
    with pytest.raises(LogFormatError, match=rf"huge\.pkl: scene {frames[3]['token']}: trajectory does not fit"):
        SceneIndex.build([tmp_path / "huge.pkl"], progress=False)
