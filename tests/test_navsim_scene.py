"""Target, history and ego-status conventions against hand-computed values."""

import numpy as np
import pytest

from walt.data.navsim import scenes_from_log
from walt.data.navsim.geometry import absolute_to_relative, quaternion_yaw, relative_to_absolute, yaw_quaternion

from helpers import frames_from_poses


def _poses_with_current(current, n=14, step=(1.0, 0.0, 0.0)):
    """n poses; frame 3 is ``current``; the others are offsets from it in the global frame."""
    poses = np.zeros((n, 3))
    for i in range(n):
        poses[i] = np.asarray(current) + (i - 3) * np.asarray(step)
    return poses


def test_rotated_translated_ego_hand_computed():
    # ego at (10, 5) heading north (pi/2): global +y is ego forward (+x), global -x is ego left (+y)
    poses = _poses_with_current((10.0, 5.0, np.pi / 2))
    poses[4] = (10.0, 8.0, np.pi / 2 + 0.1)  # 3 m north: 3 m ahead, heading +0.1
    poses[5] = (9.0, 9.0, np.pi / 2)  # 4 m north, 1 m west: (4, 1)
    poses[0] = (12.0, 2.0, np.pi / 2 - 0.2)  # 3 m south, 2 m east: (-3, -2), heading -0.2
    (scene,) = scenes_from_log(frames_from_poses(poses))
    np.testing.assert_allclose(scene.trajectory[0], [3.0, 0.0, 0.1], atol=1e-9)
    np.testing.assert_allclose(scene.trajectory[1], [4.0, 1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(scene.history[0], [-3.0, -2.0, -0.2], atol=1e-9)
    np.testing.assert_array_equal(scene.history[-1], [0.0, 0.0, 0.0])
    assert scene.trajectory.shape == (8, 3) and scene.future.shape == (10, 3) and scene.history.shape == (4, 3)
    # the target starts at t = 0.5 s (frame 4), t = 0 is excluded; future extends the target to 5 s
    np.testing.assert_allclose(scene.future[:8], scene.trajectory)
    np.testing.assert_allclose(scene.global_pose, [10.0, 5.0, np.pi / 2])


def test_heading_wraps_across_pi():
    poses = _poses_with_current((0.0, 0.0, 3.1), step=(0.0, 0.0, 0.0))
    poses[4, 2] = -3.1  # 0.0832 rad to the left, across the +-pi cut
    poses[5, 2] = 3.1 - 2 * np.pi  # the same heading as the current one, written differently
    poses[1, 2] = -3.0
    (scene,) = scenes_from_log(frames_from_poses(poses))
    assert scene.trajectory[0, 2] == pytest.approx(2 * np.pi - 6.2, abs=1e-9)
    assert scene.trajectory[1, 2] == pytest.approx(0.0, abs=1e-9)
    assert scene.history[1, 2] == pytest.approx(2 * np.pi - 6.1, abs=1e-9)
    assert np.all(np.abs(scene.future[:, 2]) <= np.pi)


def test_ego_status_is_the_current_frame_in_navsim_order():
    poses = _poses_with_current((0.0, 0.0, 0.0))
    commands = ["left"] * 3 + ["right"] + ["straight"] * 10
    (scene,) = scenes_from_log(frames_from_poses(poses, commands=commands))
    # frame i has dynamics (vx, vy, ax, ay) = (i, 10 + i, 20 + i, 30 + i); the current frame is 3
    np.testing.assert_array_equal(scene.ego_status, [3, 13, 23, 33, 0, 0, 1, 0])
    np.testing.assert_array_equal(scene.velocity, [3, 13])
    np.testing.assert_array_equal(scene.acceleration, [23, 33])
    np.testing.assert_array_equal(scene.driving_command, [0, 0, 1, 0])


def test_scene_token_is_the_current_frame():
    frames = frames_from_poses(_poses_with_current((0.0, 0.0, 0.0), n=28))
    scenes = scenes_from_log(frames)
    assert [s.token for s in scenes] == [frames[3]["token"], frames[17]["token"]]
    assert scenes[0].frame_tokens == tuple(f["token"] for f in frames[:14])
    assert scenes[0].log_name == "log_a" and scenes[0].timestamp == frames[3]["timestamp"]


def test_conversions_invert_each_other():
    rng = np.random.default_rng(0)
    origin = np.array([rng.uniform(-1e3, 1e3), rng.uniform(-1e3, 1e3), rng.uniform(-np.pi, np.pi)])
    poses = np.column_stack([rng.uniform(-50, 50, (20, 2)), rng.uniform(-np.pi, np.pi, 20)])
    rel = absolute_to_relative(poses, origin)
    back = relative_to_absolute(rel, origin)
    np.testing.assert_allclose(back[:, :2], poses[:, :2], atol=1e-9)
    np.testing.assert_allclose(np.cos(back[:, 2] - poses[:, 2]), 1.0, atol=1e-12)
    # distances from the origin are preserved by the rigid transform
    np.testing.assert_allclose(np.linalg.norm(rel[:, :2], axis=1), np.linalg.norm(poses[:, :2] - origin[:2], axis=1))


def test_quaternion_yaw():
    yaws = np.array([-3.0, -1.0, 0.0, 0.5, 3.1])
    np.testing.assert_allclose(quaternion_yaw(yaw_quaternion(yaws)), yaws, atol=1e-12)
    np.testing.assert_allclose(quaternion_yaw(2.5 * yaw_quaternion(yaws)), yaws, atol=1e-12)  # normalised first
    pitch = 0.3
    assert quaternion_yaw(np.array([np.cos(pitch / 2), 0.0, np.sin(pitch / 2), 0.0])) == pytest.approx(0.0)
