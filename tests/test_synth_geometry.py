"""The simulator's one-point geometry paths give bit for bit what the array versions give.

The embedded world is keyed by its config (and ``GENERATOR_VERSION``): a faster code path that changed
a last bit would change every log without changing the key. So each scalar shortcut is checked for
exact equality (``==`` on floats, not a tolerance) against the array code it replaces.
"""

from __future__ import annotations

import numpy as np
import pytest

from walt.data.synth.polyline import Polyline, bezier, clamp, reference_line


def _lines() -> list[Polyline]:
    road = reference_line(np.array([3.0, -2.0, 0.4]), [("straight", 40.0), ("arc", 25.0, 1.2), ("straight", 30.0)])
    return [
        road,
        road.offset(-3.5),
        bezier(np.array([0.0, 0.0, 0.0]), np.array([30.0, 12.0, 1.5])),
        Polyline(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 0.0], [10.0, 10.0]])),  # a repeated vertex
    ]


@pytest.mark.parametrize("which", range(4))
def test_project_point_equals_project(which):
    line = _lines()[which]
    rng = np.random.default_rng(which)
    s_true = rng.uniform(-5.0, line.length + 5.0, 400)
    pts = line.xy(s_true) + rng.normal(0.0, 2.0, (400, 2))
    k = min(10, len(line.points))
    pts[:k] = line.points[:k]  # on vertices: t hits the clip bounds, the lateral offset is 0
    for (x, y), near in zip(pts, np.concatenate([[None] * 100, s_true[100:]]), strict=True):
        s_ref, lat_ref = line.project(np.array([x, y]), near=near)
        s, lat = line.project_point(float(x), float(y), near=near)
        assert (s, lat) == (float(s_ref), float(lat_ref))
        assert type(s) is float and type(lat) is float


@pytest.mark.parametrize("which", range(4))
def test_point_equals_xy(which):
    line = _lines()[which]
    rng = np.random.default_rng(which)
    s = np.concatenate([rng.uniform(-1.0, line.length + 1.0, 2000), line.s, np.nextafter(line.s, np.inf)])
    for v in s:
        x, y = line.xy(v)
        assert line.point(float(v)) == (float(x), float(y))


def _pose_with_arrays(line: Polyline, s: float) -> tuple[float, float, float]:
    """``Polyline.pose`` as it was written with numpy scalars (searchsorted, array indexing, np.sin/cos)."""
    s = min(max(float(s), 0.0), line.length)
    k = min(int(np.searchsorted(line.s, s, side="right")) - 1, len(line.seg_len) - 1)
    u = (s - line.s[k]) / line.seg_len[k]
    p0, p1 = line.points[k], line.points[k + 1]
    h = line.heading[k] + u * (line.heading[k + 1] - line.heading[k])
    x, y = float(p0[0] + u * (p1[0] - p0[0])), float(p0[1] + u * (p1[1] - p0[1]))
    return x, y, float(np.arctan2(np.sin(h), np.cos(h)))


@pytest.mark.parametrize("which", range(4))
def test_pose_equals_its_array_form(which):
    line = _lines()[which]
    s = np.concatenate([np.random.default_rng(which).uniform(-1.0, line.length + 1.0, 500), line.s, [0.0, line.length]])
    for v in s:
        assert line.pose(float(v)) == _pose_with_arrays(line, float(v))


def test_clamp_is_np_clip():
    values = [-2.5, -0.0, 0.0, 0.3, 1.0, 7.0, float("inf"), -float("inf")]
    for x in values:
        for lo, hi in ((0.0, 1.0), (-1.0, 0.0), (2.0, 1.0)):  # lo > hi: both give hi
            got, want = clamp(x, lo, hi), float(np.clip(x, lo, hi))
            assert got == want and np.signbit(got) == np.signbit(want)
    assert np.isnan(clamp(float("nan"), 0.0, 1.0))
