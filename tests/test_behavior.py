"""The behaviour rule on trajectories whose class is known by construction."""

import numpy as np
import pytest

from walt.data.behavior import CLASS_INDEX, OTHER, label_behavior

T = 0.5 * np.arange(1, 9)  # target times


def _traj(x, y, heading):
    return np.stack([x, y, heading], axis=-1)[None]


def _label(traj, speed, history=None):
    if history is None:  # moving at `speed` for the last 1.5 s
        hx = speed * np.array([-1.5, -1.0, -0.5, 0.0])
        history = np.stack([hx, np.zeros(4), np.zeros(4)], -1)[None]
    ego = np.array([[speed, 0, 0, 0, 0, 1, 0, 0]], float)
    b, brake, curve = label_behavior(history, traj, ego)
    return int(b[0]), bool(brake[0]), bool(curve[0])


def _lane_change(sign, width=3.5, speed=10.0):
    s = T / 4.0  # smooth S: y = w (3 s^2 - 2 s^3), heading = atan(dy/dx)
    y = sign * width * (3 * s**2 - 2 * s**3)
    dy = sign * width * (6 * s - 6 * s**2) / 4.0
    return _traj(speed * T, y, np.arctan2(dy, speed))


def _arc(radius, speed, sign=1):
    phi = speed * T / radius
    return _traj(radius * np.sin(phi), sign * radius * (1 - np.cos(phi)), sign * phi)


def test_straight_cruise():
    assert _label(_traj(10 * T, 0 * T, 0 * T), 10.0) == (CLASS_INDEX["straight"], False, False)


@pytest.mark.parametrize(("sign", "name"), [(1, "left_lane_change"), (-1, "right_lane_change")])
def test_lane_changes(sign, name):
    assert _label(_lane_change(sign), 10.0)[0] == CLASS_INDEX[name]


@pytest.mark.parametrize(("sign", "name"), [(1, "left_turn"), (-1, "right_turn")])
def test_turns(sign, name):
    assert _label(_arc(15.0, 6.0, sign), 6.0)[0] == CLASS_INDEX[name]  # 1.6 rad in 4 s


def test_gentle_curve_is_straight_with_curve_tag():
    label, braking, curve = _label(_arc(150.0, 12.0), 12.0)  # 0.32 rad over 4 s
    assert label == CLASS_INDEX["straight"] and curve and not braking


def test_curve_entry_is_not_a_lane_change():
    # heading grows quadratically with arc length (clothoid entry) up to 0.4 rad
    s = np.linspace(0, 48, 801)
    heading = 0.4 * (s / 48) ** 2
    x = np.concatenate([[0], np.cumsum(np.cos(heading[1:]) * np.diff(s))])
    y = np.concatenate([[0], np.cumsum(np.sin(heading[1:]) * np.diff(s))])
    k = np.searchsorted(s, 12 * T)
    assert _label(_traj(x[k], y[k], heading[k]), 12.0)[0] == CLASS_INDEX["straight"]


def test_start_from_standstill():
    still = np.zeros((1, 4, 3))
    x = 0.75 * T**2  # 1.5 m/s^2 from rest
    assert _label(_traj(x, 0 * T, 0 * T), 0.0, history=still)[0] == CLASS_INDEX["start"]


def test_standing_and_reversing_are_other():
    still = np.zeros((1, 4, 3))
    assert _label(_traj(0 * T, 0 * T, 0 * T), 0.0, history=still)[0] == OTHER
    assert _label(_traj(-0.5 * T, 0 * T, 0 * T), 0.5)[0] == OTHER


def test_braking_tag():
    v0, a = 10.0, -2.0
    x = v0 * T + 0.5 * a * T**2
    label, braking, _ = _label(_traj(x, 0 * T, 0 * T), v0)
    assert label == CLASS_INDEX["straight"] and braking
    assert not _label(_traj(v0 * T - 0.1 * T**2, 0 * T, 0 * T), v0)[1]  # mild slowing is not braking


def test_u_turn_keeps_its_side():
    # a left U-turn of radius 5 m at 4.5 m/s: 3.6 rad of heading change, wrapped to -2.7 rad in the poses
    traj = _arc(5.0, 4.5)
    traj[..., 2] = np.arctan2(np.sin(traj[..., 2]), np.cos(traj[..., 2]))
    assert traj[0, -1, 2] < 0 and traj[0, -1, 0] < 0  # it ends behind the start, facing back
    assert _label(traj, 4.5)[0] == CLASS_INDEX["left_turn"]


def test_curve_tag_is_for_bends_not_turns():
    assert not _label(_arc(15.0, 6.0), 6.0)[2]  # a turn is not a curve
    still = np.zeros((1, 4, 3))
    phi = 0.3 * (T / 4.0) ** 2  # pulling away from a stop along a bend
    x = 0.75 * T**2
    label, _, curve = _label(_traj(x * np.cos(phi), x * np.sin(phi) / 3, phi), 0.0, history=still)
    assert label == CLASS_INDEX["start"] and curve


@pytest.mark.parametrize(("sign", "name"), [(1, "left_lane_change"), (-1, "right_lane_change")])
def test_lane_change_still_under_way(sign, name):
    # 3.5 m over 5 s: at 4 s the ego is 3.1 m across, its heading a third of the way back from the peak
    s = T / 5.0
    y = sign * 3.5 * (3 * s**2 - 2 * s**3)
    heading = np.arctan2(sign * 3.5 * (6 * s - 6 * s**2) / 5.0, 10.0)
    assert _label(_traj(10 * T, y, heading), 10.0)[0] == CLASS_INDEX[name]


def test_curve_entry_with_growing_heading_stays_straight():
    phi = 0.3 * (T / 4.0) ** 2  # the heading only grows: a bend, not a lane change
    x = 12.0 * T
    y = np.cumsum(np.r_[0.0, np.diff(x)] * np.sin(phi))
    assert _label(_traj(x, y, phi), 12.0)[0] == CLASS_INDEX["straight"]
