"""The kinematics of a plan that the comfort checks react to, from its poses alone.

A plan is P future poses (x, y, yaw) at ``dt`` = 0.5 s in the frame of the current pose, which is
the origin. With the origin prepended, finite differences give per waypoint the velocity (m/s),
the acceleration (m/s^2; from the second waypoint on it is a difference of velocities, for the
first the velocity itself, since the current velocity is not part of the plan) and the yaw rate
(rad/s). NAVSIM's extended comfort (EC) compares the accelerations, jerks, yaw rates and yaw
accelerations of two consecutive plans, so a tokenizer's errors in these quantities, not only in
the poses, decide how consistent its decoded plans are.
"""

from __future__ import annotations

import torch

DT = 0.5  # s between waypoints (NAVSIM's 2 Hz trajectories)


def kinematics(poses: torch.Tensor, dt: float = DT) -> dict[str, torch.Tensor]:
    """(B, P, 3) poses -> ``velocity`` (B, P, 2), ``acceleration`` (B, P, 2), ``yaw_rate`` (B, P)."""
    origin = torch.zeros_like(poses[:, :1])
    path = torch.cat([origin, poses], dim=1)  # (B, P + 1, 3)
    velocity = (path[:, 1:, :2] - path[:, :-1, :2]) / dt
    previous = torch.cat([torch.zeros_like(velocity[:, :1]), velocity[:, :-1]], dim=1)
    return {
        "velocity": velocity,
        "acceleration": (velocity - previous) / dt,
        "yaw_rate": (path[:, 1:, 2] - path[:, :-1, 2]) / dt,
    }


def kinematic_l1(pred: torch.Tensor, target: torch.Tensor, dt: float = DT) -> torch.Tensor:
    """Per plan, the sum of the absolute errors of its velocities, accelerations and yaw rates
    (in their own units), averaged over the batch: (B, P, 3) x 2 -> scalar."""
    a, b = kinematics(pred, dt), kinematics(target, dt)
    per_plan = sum((a[k] - b[k]).abs().flatten(1).sum(1) for k in a)
    return per_plan.mean()
