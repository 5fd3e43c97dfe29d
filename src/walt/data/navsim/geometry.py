"""SE(2) conventions of NAVSIM (rear-axle frame, x forward, y left, heading CCW in radians)."""

from __future__ import annotations

import numpy as np


def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """Wrap to [-pi, pi] as navsim does: ``atan2(sin, cos)``."""
    return np.arctan2(np.sin(theta), np.cos(theta))


def quaternion_yaw(q: np.ndarray) -> np.ndarray:
    """Yaw of quaternions ``q`` (..., 4) ordered [w, x, y, z].

    navsim takes ``Quaternion(w, x, y, z).yaw_pitch_roll[0]`` from pyquaternion, whose z-y'-x''
    decomposition gives ``atan2(2 (w z - x y), 1 - 2 (y^2 + z^2))`` after normalising ``q``.
    For a pure yaw rotation this is the usual heading; with pitch and roll it differs slightly
    from the textbook ZYX formula, so we follow pyquaternion's.
    """
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (w * z - x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_quaternion(yaw: np.ndarray) -> np.ndarray:
    """[w, x, y, z] of a rotation by ``yaw`` about +z (the inverse of :func:`quaternion_yaw` for flat poses)."""
    yaw = np.asarray(yaw, dtype=np.float64)
    zeros = np.zeros_like(yaw)
    return np.stack([np.cos(yaw / 2), zeros, zeros, np.sin(yaw / 2)], axis=-1)


def absolute_to_relative(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Express global poses (..., T, 3) in the frame of ``origin`` (..., 3).

    ``p_rel = R(-theta0) (p - p0)``, ``theta_rel = wrap(theta - theta0)``
    (navsim ``convert_absolute_to_relative_se2_array``).
    """
    poses = np.asarray(poses, dtype=np.float64)
    origin = np.asarray(origin, dtype=np.float64)[..., None, :]  # (..., 1, 3)
    c, s = np.cos(origin[..., 2]), np.sin(origin[..., 2])
    dx = poses[..., 0] - origin[..., 0]
    dy = poses[..., 1] - origin[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(poses[..., 2] - origin[..., 2])], axis=-1)


def relative_to_absolute(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Inverse of :func:`absolute_to_relative`: SE(2) composition ``origin ∘ pose``, heading wrapped."""
    poses = np.asarray(poses, dtype=np.float64)
    origin = np.asarray(origin, dtype=np.float64)[..., None, :]
    c, s = np.cos(origin[..., 2]), np.sin(origin[..., 2])
    x = origin[..., 0] + c * poses[..., 0] - s * poses[..., 1]
    y = origin[..., 1] + s * poses[..., 0] + c * poses[..., 1]
    return np.stack([x, y, wrap_angle(origin[..., 2] + poses[..., 2])], axis=-1)
