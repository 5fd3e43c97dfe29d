"""Log pickles: round trip, numpy-1 pickles, and a restricted unpickler that runs nothing."""

import os
import pickle

import numpy as np
import pytest

from walt.data.navsim import LogFormatError, read_log, write_log

from helpers import straight_frames


def _assert_equal(a, b):
    assert type(a) is type(b)
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _assert_equal(a[k], b[k])
    elif isinstance(a, list | tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_equal(x, y)
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    else:
        assert a == b


_assert_frames_equal = _assert_equal


def test_round_trip(tmp_path):
    frames = straight_frames(16)
    write_log(tmp_path / "a.pkl", frames)
    _assert_frames_equal(read_log(tmp_path / "a.pkl"), frames)
    assert [p.name for p in tmp_path.iterdir()] == ["a.pkl"]  # no temporary files left


@pytest.mark.parametrize("protocol", [2, 3, 4, 5])
def test_every_pickle_protocol_reads(tmp_path, protocol):
    frames = straight_frames(3)
    frames[0]["extra"] = {"scalar": np.float64(2.5), "ids": {1, 2}, "names": np.array(["car", "bus"]), "b": b"\x00"}
    (tmp_path / "p.pkl").write_bytes(pickle.dumps(frames, protocol=protocol))
    out = read_log(tmp_path / "p.pkl")
    _assert_frames_equal(out, frames)
    assert out[0]["extra"]["ids"] == {1, 2} and out[0]["extra"]["scalar"] == 2.5


def test_numpy1_style_pickle_reads(tmp_path):
    frames = straight_frames(4)
    data = pickle.dumps(frames, protocol=2).replace(b"numpy._core", b"numpy.core")
    assert b"numpy.core.multiarray" in data and b"numpy._core" not in data
    (tmp_path / "old.pkl").write_bytes(data)
    _assert_frames_equal(read_log(tmp_path / "old.pkl"), frames)


class _Evil:
    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        return (os.system, (f"touch {self.target}",))


class _EvalEvil:
    def __reduce__(self):
        return (eval, ("__import__('os').getcwd()",))


@pytest.mark.parametrize("payload", ["system", "eval"])
def test_restricted_unpickler_refuses_code(tmp_path, payload):
    marker = tmp_path / "pwned"
    evil = _Evil(marker) if payload == "system" else _EvalEvil()
    frames = straight_frames(2)
    frames[1]["anns"] = evil
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps(frames))
    with pytest.raises(LogFormatError) as err:
        read_log(path)
    assert str(path) in str(err.value) and "refusing to load global" in str(err.value)
    assert ("system" in str(err.value)) if payload == "system" else ("eval" in str(err.value))
    assert not marker.exists()


def test_not_a_list_and_truncated(tmp_path):
    (tmp_path / "dict.pkl").write_bytes(pickle.dumps({"token": "x"}))
    with pytest.raises(LogFormatError, match=r"dict\.pkl: holds a dict"):
        read_log(tmp_path / "dict.pkl")
    data = pickle.dumps(straight_frames(4))
    (tmp_path / "cut.pkl").write_bytes(data[: len(data) // 2])
    with pytest.raises(LogFormatError, match=r"cut\.pkl: corrupt pickle"):
        read_log(tmp_path / "cut.pkl")
    (tmp_path / "mixed.pkl").write_bytes(pickle.dumps([{"token": "a"}, 3]))
    with pytest.raises(LogFormatError, match="frame 1 is a int"):
        read_log(tmp_path / "mixed.pkl")


def test_write_is_atomic(tmp_path):
    path = tmp_path / "a.pkl"
    write_log(path, straight_frames(3))
    before = path.read_bytes()
    frames = straight_frames(3)
    frames[2]["bad"] = lambda: None  # cannot be pickled: the write fails half-way
    with pytest.raises((pickle.PicklingError, AttributeError, TypeError)):
        write_log(path, frames)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.pkl"]


FORGED = r"""
import pickle, sys
import numpy as np
from numpy._core.multiarray import _reconstruct, scalar
from walt.data.navsim import LogFormatError, read_log

class ForgedDtype:  # an object dtype whose pickled state strips the reference-counting flags
    def __reduce__(self):
        return (np.dtype, ("O8", False, True), (3, "|", None, None, None, -1, -1, 0))

class Structured:
    def __reduce__(self):
        return (np.dtype, ("V8", False, True), (3, "|", None, ("a",), {"a": (np.dtype("O"), 0)}, 8, 1, 0))

class Array:
    def __init__(self, dtype):
        self.dtype = dtype
    def __reduce__(self):
        data = (0x41414141).to_bytes(8, "little")
        return (_reconstruct, (np.ndarray, (0,), b"b"), (1, (1,), self.dtype, False, data))

class Scalar:
    def __reduce__(self):
        return (scalar, (ForgedDtype(), (0x41414141).to_bytes(8, "little")))

for payload, what in [(Array(ForgedDtype()), "forged flags"), (Array(Structured()), "structured dtype"),
                      (Scalar(), "forged flags")]:
    path = sys.argv[1]
    with open(path, "wb") as f:
        pickle.dump([{"token": "t", "ego2global_translation": payload}], f)
    try:
        frames = read_log(path)
    except LogFormatError as e:
        assert what in str(e) and path in str(e), str(e)
    else:
        raise SystemExit("a forged dtype was accepted")
print("refused")
"""


def test_forged_numpy_dtypes_are_refused_without_crashing(tmp_path):
    import subprocess
    import sys

    # in a subprocess: if the check failed, numpy would read attacker bytes as pointers and crash
    out = subprocess.run([sys.executable, "-c", FORGED, str(tmp_path / "forged.pkl")], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "refused", out.stderr


def test_object_arrays_of_safe_values_read(tmp_path):
    frames = straight_frames(2)
    frames[0]["names"] = np.array(["car", None, 3], dtype=object)
    frames[0]["nested"] = np.array([np.zeros(2), np.ones(3)], dtype=object)
    (tmp_path / "o.pkl").write_bytes(pickle.dumps(frames))
    out = read_log(tmp_path / "o.pkl")
    assert type(out[0]["names"]) is np.ndarray and out[0]["names"].tolist() == ["car", None, 3]
    assert type(out[0]["nested"][1]) is np.ndarray and out[0]["nested"][1].tolist() == [1.0, 1.0, 1.0]
    assert type(out[1]["can_bus"]) is np.ndarray  # plain arrays, not the unpickler's checked subclass


def test_frames_list_navsims_eight_cameras(tmp_path):
    """navsim's ``Scene`` reads every camera entry of every frame, even with no sensor loaded
    (experiments/results/navsim_devkit/README.md): each is there, with its path and calibration."""
    from walt.data.navsim.frames import CAMERAS

    frames = straight_frames(3, log_name="log_c")
    write_log(tmp_path / "log_c.pkl", frames)
    for frame in read_log(tmp_path / "log_c.pkl"):
        assert [name.lower() for name in frame["cams"]] == [
            "cam_f0",
            "cam_l0",
            "cam_l1",
            "cam_l2",
            "cam_r0",
            "cam_r1",
            "cam_r2",
            "cam_b0",
        ]
        for name, cam in frame["cams"].items():
            assert cam["data_path"] == f"log_c/{name}/{frame['token']}.jpg"
            assert np.array_equal(cam["sensor2lidar_rotation"], np.eye(3)) and cam["cam_intrinsic"].shape == (3, 3)
            assert cam["sensor2lidar_translation"].shape == (3,) and cam["distortion"].shape == (5,)
    assert CAMERAS[0] == "CAM_F0" and len(CAMERAS) == 8
