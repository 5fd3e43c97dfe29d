"""The kinematics of a plan that NAVSIM's extended comfort (EC) compares, from its poses alone.

A plan is P future poses (x, y, yaw) at ``dt`` = 0.5 s in the frame of the current pose, which is
the origin. With the origin prepended, finite differences give the velocity (P values, m/s), the
acceleration (P - 1, m/s^2), the jerk (P - 2, m/s^3), the yaw rate (P, rad/s) and the yaw
acceleration (P - 1, rad/s^2). EC compares the accelerations, jerks, yaw rates and yaw
accelerations of two consecutive plans against thresholds (``walt.eval.comfort.EC_THRESHOLDS``),
so a tokenizer's errors in these signals, not only in the poses, decide how consistent its decoded
plans are.
"""

from __future__ import annotations

import torch

from walt.eval.comfort import EC_THRESHOLDS  # EC's bounds on the RMS difference of two plans' signals

DT = 0.5  # s between waypoints (NAVSIM's 2 Hz trajectories)


def kinematics(poses: torch.Tensor, dt: float = DT) -> dict[str, torch.Tensor]:
    """(B, P, 3) poses -> ``velocity`` (B, P, 2), ``acceleration`` (B, P - 1, 2), ``jerk`` (B, P - 2, 2),
    ``yaw_rate`` (B, P) and ``yaw_acceleration`` (B, P - 1)."""
    path = torch.cat([torch.zeros_like(poses[:, :1]), poses], dim=1)  # (B, P + 1, 3)
    velocity = torch.diff(path[..., :2], dim=1) / dt
    acceleration = torch.diff(velocity, dim=1) / dt
    turn = torch.diff(path[..., 2], dim=1)
    yaw_rate = torch.atan2(torch.sin(turn), torch.cos(turn)) / dt  # poses' yaws are wrapped to [-pi, pi)
    return {
        "velocity": velocity,
        "acceleration": acceleration,
        "jerk": torch.diff(acceleration, dim=1) / dt,
        "yaw_rate": yaw_rate,
        "yaw_acceleration": torch.diff(yaw_rate, dim=1) / dt,
    }


def kinematic_l1(pred: torch.Tensor, target: torch.Tensor, dt: float = DT) -> torch.Tensor:
    """Per plan, the sum of the absolute errors of EC's four signals, each in units of its EC
    threshold (an error of one threshold in any signal costs 1), averaged over the batch:
    (B, P, 3) x 2 -> scalar."""
    a, b = kinematics(pred, dt), kinematics(target, dt)
    per_plan = sum((a[k] - b[k]).abs().flatten(1).sum(1) / tau for k, tau in EC_THRESHOLDS.items())
    return per_plan.mean()


def kinematic_errors(pred: torch.Tensor, target: torch.Tensor, dt: float = DT) -> dict[str, torch.Tensor]:
    """The mean absolute error of each of EC's four signals, in its own unit (m/s^2, m/s^3, rad/s, rad/s^2):
    (B, P, 3) x 2 -> ``{signal: scalar}``."""
    a, b = kinematics(pred, dt), kinematics(target, dt)
    return {k: (a[k] - b[k]).abs().mean() for k in EC_THRESHOLDS}
