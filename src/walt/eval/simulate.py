"""NAVSIM's closed-loop replay of a plan: 8 local poses -> 10 Hz reference -> LQR tracker + kinematic bicycle.

Follows navsim's PDM simulation (``PDMSimulator`` with nuPlan's batch LQR tracker and batch
kinematic bicycle model, as restated in the NAVSIM papers' devkit): the plan's poses are composed
onto the initial rear-axle pose, the initial state is prepended, the 9 states are interpolated to
41 poses at 0.1 s, and a batch of proposals is tracked for 40 steps of 0.1 s. Only the reference
*poses* matter; the tracker re-derives speed and curvature profiles from them by regularised least
squares. Everything is float64 numpy, vectorised over the batch.

State layout (navsim's ``StateIndex``): x, y, heading, vx, vy, ax, ay, steering angle, steering
rate, yaw rate, yaw acceleration, at the rear axle; velocities and accelerations in the body frame.
"""

from __future__ import annotations

import numpy as np

from walt.data.navsim.geometry import relative_to_absolute
from walt.vehicle import LENGTH, REAR_TO_CENTER, WHEEL_BASE, WIDTH

DT = 0.1  # s, the scorer's simulation step
STEPS = 40  # 4 s
NUM_STATES = 11
X, Y, HEADING, VX, VY, AX, AY, STEER, STEER_RATE, YAW_RATE, YAW_ACC = range(NUM_STATES)

# tracker (nuPlan's BatchLQRTracker defaults, as navsim configures it)
HORIZON = 10
JERK_PENALTY = 1e-4
CURVATURE_RATE_PENALTY = 1e-2
INITIAL_CURVATURE_PENALTY = 1e-10
Q_LONGITUDINAL, R_LONGITUDINAL = 10.0, 1.0
Q_LATERAL, R_LATERAL = np.array([1.0, 10.0, 0.0]), 1.0
STOP_VELOCITY, STOP_GAIN = 0.2, 0.5
# bicycle
ACCEL_TIME_CONSTANT, STEER_TIME_CONSTANT = 0.2, 0.05
MAX_STEER = np.pi / 3


def principal_value(angle: np.ndarray) -> np.ndarray:
    """Wrap to [-pi, pi) (nuPlan's ``principal_value``)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


# ------------------------------------------------------------------------------------ the reference


def _start_times(start_us, batch: int) -> np.ndarray | None:
    """Scene start times (B,) in integer microseconds, or None."""
    return None if start_us is None else np.broadcast_to(np.asarray(start_us, dtype=np.int64), (batch,))


def _navsim_stamps_us(start_us: np.ndarray, offsets_s: np.ndarray) -> np.ndarray:
    """(B, N) integer microseconds after each start of ``offsets_s`` (N,) as navsim stamps them.

    navsim works in float seconds: the start is nuPlan's ``TimePoint.time_s`` (``time_us * 1e-6``),
    the offsets are added to it and the sum goes back to a ``TimePoint`` as ``int(t * 1e6)``, i.e.
    truncated. At a real start time (~1.6e9 s, where a float second resolves ~0.24 us) that lands
    1 us early for most offsets.
    """
    start_s = start_us.astype(np.float64) * 1e-6
    stamps = offsets_s[None, :] + start_s[:, None]
    return (stamps * 1e6).astype(np.int64) - start_us[:, None]


def _interpolate_poses(glob: np.ndarray, knots_us: np.ndarray, query_us: np.ndarray) -> np.ndarray:
    """(B, Q, 3) poses at ``query_us`` (B, Q) from poses ``glob`` (B, K, 3) at ``knots_us`` (B, K): x and y
    linear in time, the heading unwrapped along the knots, interpolated and wrapped (nuPlan's
    ``InterpolatedTrajectory``)."""
    heading = np.unwrap(glob[..., 2], axis=1)  # shortest turn between consecutive poses
    out = np.empty((len(glob), query_us.shape[1], 3))
    for k, src in enumerate((glob[..., 0], glob[..., 1], heading)):
        out[..., k] = np.stack([np.interp(q, t, row) for q, t, row in zip(query_us, knots_us, src, strict=True)])
    out[..., 2] = principal_value(out[..., 2])
    return out


def _sample_times_us(knots_us: np.ndarray, start_us: np.ndarray | None) -> np.ndarray:
    """(B, 41) microseconds after the start where the scorer samples a trajectory, clipped to its span.

    navsim (``get_trajectory_as_array``) samples at ``int((0.1 j + t0_s) * 1e6)``, j = 0 ... 40, and
    clips to the trajectory's first and last time stamps; without a start time: at exact 0.1 j.
    """
    offsets_s = np.arange(STEPS + 1) * DT
    if start_us is None:
        query = np.broadcast_to(np.round(offsets_s * 1e6).astype(np.int64), knots_us.shape[:1] + offsets_s.shape)
    else:
        query = _navsim_stamps_us(start_us, offsets_s)
    return np.clip(query, knots_us[:, :1], knots_us[:, -1:])


def interpolate_plan(initial_state: np.ndarray, poses: np.ndarray, interval: float = 0.5, start_us=None) -> np.ndarray:
    """Global rear-axle reference (B, 41, 3) at 0, 0.1, ..., 4 s from local plans (B, T, 3).

    The plan's poses sit at ``interval, 2 interval, ...`` in the initial rear-axle frame; the
    initial pose is prepended, x and y are interpolated linearly in time and the heading along the
    shortest turn between neighbours. Sample times beyond the plan are clipped to its last pose
    (a plan shorter than 4 s stands still at its end); a longer plan is cut at 4 s.

    ``start_us`` (int or (B,) ints), the scene's start time in microseconds: the pose and sample
    times then follow navsim's arithmetic exactly. navsim stamps the plan's poses with nuPlan's
    ``_get_fixed_timesteps`` (float seconds ``interval (k + 1) + t0_s``) and ``TimePoint(int(t * 1e6))``,
    keeps the initial state at ``t0_us`` and samples at ``int((0.1 j + t0_s) * 1e6)`` clipped to the
    plan's span, so most knots and samples sit 1 us early (up to ~2e-5 m of reference). Without it
    (``None``): exact times ``interval (k + 1)`` and ``0.1 j``.
    """
    initial_state = np.asarray(initial_state, dtype=np.float64)
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[-1] != 3 or initial_state.shape != (len(poses), 7):
        raise ValueError(f"need initial states (B, 7) and plans (B, T, 3); got {initial_state.shape}, {poses.shape}")
    b, t, _ = poses.shape
    glob = np.concatenate([initial_state[:, None, :3], relative_to_absolute(poses, initial_state[:, :3])], axis=1)
    start = _start_times(start_us, b)
    offsets_s = np.arange(t) * interval + interval
    if start is None:
        later = np.broadcast_to(np.round(offsets_s * 1e6).astype(np.int64), (b, t))
    else:
        later = _navsim_stamps_us(start, offsets_s)
    knots_us = np.concatenate([np.zeros((b, 1), dtype=np.int64), later], axis=1)  # the initial state at t0
    return _interpolate_poses(glob, knots_us, _sample_times_us(knots_us, start))


def sample_reference(reference: np.ndarray, start_us=None) -> np.ndarray:
    """A 10 Hz reference (B, 41, 3), poses at exact 0.1 s steps from the start, as the scorer samples it.

    navsim's PDM-Closed trajectory is stamped in integer microseconds (``t0_us + 100000 k``), but
    ``get_trajectory_as_array`` samples it at ``int((0.1 j + t0_s) * 1e6)``, 1 us early for most
    start times: each pose is then interpolated 1e-5 of the way back to its predecessor. Without
    ``start_us`` the poses are returned unchanged.
    """
    reference = np.asarray(reference, dtype=np.float64)
    if reference.ndim != 3 or reference.shape[1:] != (STEPS + 1, 3):
        raise ValueError(f"reference must be (B, {STEPS + 1}, 3); got {reference.shape}")
    start = _start_times(start_us, len(reference))
    if start is None:
        return reference.copy()
    knots_us = np.broadcast_to(np.arange(STEPS + 1, dtype=np.int64) * round(DT * 1e6), (len(reference), STEPS + 1))
    return _interpolate_poses(reference, knots_us, _sample_times_us(knots_us, start))


# ------------------------------------------------------------------------------- profiles from poses


def _lower_triangular_design(coef: np.ndarray) -> np.ndarray:
    """(B, M, M) design of ``y_k = coef_k (u_0 + dt sum_{j<k} u'_j)`` with unknowns [u_0, u'_0 .. u'_{M-2}]."""
    m = coef.shape[-1]
    steps = np.tril(np.ones((m, m)), k=-1)[:, :-1] * DT  # k > j: the derivative j has acted on step k
    design = np.concatenate([np.ones((m, 1)), steps], axis=1)  # (M, M)
    return coef[..., None] * design


def _regularised_lstsq(a: np.ndarray, y: np.ndarray, penalty: np.ndarray) -> np.ndarray:
    """argmin ||y - A x||^2 + x^T P x for a batch: the normal equations (A^T A + P) x = A^T y.

    navsim multiplies by the pseudo-inverse of the normal matrix; the matrix is symmetric positive
    definite here (the penalties make it so), where the pseudo-inverse is the inverse, so a direct
    solve gives the same x (to rounding, ~1e-13 in the tracked states) at a fraction of the SVD's cost.
    """
    a_t = np.swapaxes(a, -1, -2)
    return np.linalg.solve(a_t @ a + penalty, (a_t @ y[..., None]))[..., 0]


def _profile(initial: np.ndarray, rates: np.ndarray) -> np.ndarray:
    return np.concatenate([initial[:, None], initial[:, None] + DT * np.cumsum(rates, axis=1)], axis=1)


def navsim_jerk_matrix(rows: int) -> np.ndarray:
    """The (rows, rows + 1) matrix that navsim's speed fit penalises the accelerations with.

    navsim (``batch_lqr_utils._make_banded_difference_matrix``, every version to date) means a
    first-difference matrix but writes ``+I`` into columns ``1:`` and then *assigns* ``-I`` into
    columns ``:-1``, which overwrites the +1s wherever the two slices overlap. What it computes is
    row i = -e_i, with only the last row keeping its +1 in the final column: the penalty is on the
    accelerations themselves (and on the last difference), not on their differences. walt uses the
    same matrix on purpose: every official PDMS / EPDMS is computed with it, and the textbook
    difference matrix moves the tracked states of speed-varying plans by up to ~0.2 m/s^2.
    """
    out = np.zeros((rows, rows + 1))
    out[np.arange(rows), np.arange(rows)] = -1.0
    out[-1, -1] = 1.0
    return out


def reference_profiles(reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Speed and curvature profiles (B, 40) fitted to the reference poses (B, 41, 3)."""
    xy = np.diff(reference[..., :2], axis=1)  # (B, 40, 2)
    dtheta = principal_value(np.diff(reference[..., 2], axis=1))  # (B, 40)
    heading = reference[:, :-1, 2]
    b, m = dtheta.shape
    # speed: d_k = dt v_k (cos, sin)(theta_k), v_k = v0 + dt sum_{j<k} a_j, with navsim's "jerk" penalty
    a_x = _lower_triangular_design(DT * np.cos(heading))
    a_y = _lower_triangular_design(DT * np.sin(heading))
    design = np.stack([a_x, a_y], axis=2).reshape(b, 2 * m, m)  # rows: dx_0, dy_0, dx_1, ...
    jerk = np.concatenate([np.zeros((m - 2, 1)), navsim_jerk_matrix(m - 2)], axis=1)  # v0 is not penalised
    x = _regularised_lstsq(design, xy.reshape(b, 2 * m), JERK_PENALTY * jerk.T @ jerk)
    speed = _profile(x[:, 0], x[:, 1:])  # (B, 40)
    # curvature: dtheta_k = dt v_k kappa_k, kappa_k = kappa0 + dt sum_{j<k} kdot_j
    penalty = np.diag([INITIAL_CURVATURE_PENALTY] + [CURVATURE_RATE_PENALTY] * (m - 1))
    x = _regularised_lstsq(_lower_triangular_design(DT * speed), dtheta, penalty)
    curvature = _profile(x[:, 0], x[:, 1:])
    return speed, curvature


# ------------------------------------------------------------------------------------------ tracker


def lqr_command(state: np.ndarray, reference: np.ndarray, speed, curvature, i: int) -> tuple[np.ndarray, np.ndarray]:
    """Acceleration and steering-rate commands (B,) at iteration ``i`` (0 ... 39)."""
    ref_idx = min(i + HORIZON, STEPS - 1)
    v = state[:, VX]
    v_ref = speed[:, ref_idx]
    kappa = curvature[:, i:ref_idx]
    kappa = np.concatenate([kappa, np.repeat(curvature[:, ref_idx : ref_idx + 1], HORIZON - kappa.shape[1], 1)], 1)
    ref = reference[:, i]
    dx, dy = state[:, X] - ref[:, 0], state[:, Y] - ref[:, 1]
    lateral = np.stack(
        [
            -dx * np.sin(ref[:, 2]) + dy * np.cos(ref[:, 2]),
            principal_value(state[:, HEADING] - ref[:, 2]),
            state[:, STEER],
        ],
        axis=-1,
    )  # (B, 3)
    stop = (v_ref <= STOP_VELOCITY) & (v <= STOP_VELOCITY)
    # longitudinal one-step LQR over the horizon: A = 1, B = N dt
    b_lon = HORIZON * DT
    accel = -(b_lon * Q_LONGITUDINAL * (v - v_ref)) / (b_lon * Q_LONGITUDINAL * b_lon + R_LONGITUDINAL)
    # lateral: compose the linearised error dynamics over the horizon with a constant steering rate
    n = len(state)
    a_tot = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    b_tot = np.zeros((n, 3))
    g_tot = np.zeros((n, 3))
    for j in range(HORIZON):
        vj = v + accel * DT * j
        a_j = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        a_j[:, 0, 1] = vj * DT
        a_j[:, 1, 2] = vj * DT / WHEEL_BASE
        g_j = np.zeros((n, 3))
        g_j[:, 1] = -vj * kappa[:, j] * DT
        a_tot = a_j @ a_tot
        b_tot = (a_j @ b_tot[..., None])[..., 0] + np.array([0.0, 0.0, DT])
        g_tot = (a_j @ g_tot[..., None])[..., 0] + g_j
    free = (a_tot @ lateral[..., None])[..., 0] + g_tot
    free[:, 1:] = principal_value(free[:, 1:])
    steer_rate = -(b_tot * Q_LATERAL * free).sum(-1) / ((b_tot * Q_LATERAL * b_tot).sum(-1) + R_LATERAL)
    accel = np.where(stop, -STOP_GAIN * (v - v_ref), accel)
    steer_rate = np.where(stop, 0.0, steer_rate)
    return accel, steer_rate


def bicycle_step(state: np.ndarray, accel_cmd: np.ndarray, steer_rate_cmd: np.ndarray) -> np.ndarray:
    """One 0.1 s step of the kinematic bicycle (rear-axle reference) with first-order actuator lags."""
    accel = state[:, AX] + DT / (DT + ACCEL_TIME_CONSTANT) * (accel_cmd - state[:, AX])
    ideal = state[:, STEER] + DT * steer_rate_cmd
    lagged = state[:, STEER] + DT / (DT + STEER_TIME_CONSTANT) * (ideal - state[:, STEER])
    steer_rate = (lagged - state[:, STEER]) / DT
    v, theta = state[:, VX], state[:, HEADING]
    out = np.empty_like(state)
    out[:, X] = state[:, X] + DT * v * np.cos(theta)
    out[:, Y] = state[:, Y] + DT * v * np.sin(theta)
    out[:, HEADING] = principal_value(theta + DT * v * np.tan(state[:, STEER]) / WHEEL_BASE)
    out[:, VX] = v + DT * accel
    out[:, VY] = 0.0
    out[:, STEER] = np.clip(state[:, STEER] + DT * steer_rate, -MAX_STEER, MAX_STEER)
    out[:, YAW_RATE] = out[:, VX] * np.tan(out[:, STEER]) / WHEEL_BASE
    out[:, AX] = accel
    out[:, AY] = 0.0
    out[:, YAW_ACC] = (out[:, YAW_RATE] - state[:, YAW_RATE]) / DT
    out[:, STEER_RATE] = steer_rate
    return out


def simulate(initial_state: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Track a 10 Hz reference: initial_state (B, 7) = [x, y, heading, vx, vy, ax, ay] (rear axle,
    body-frame velocity and acceleration), reference (B, 41, 3) global rear-axle poses at 0.1 s ->
    states (B, 41, 11) float64 in navsim's StateIndex layout, row 0 the initial state."""
    initial_state = np.asarray(initial_state, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    if initial_state.ndim != 2 or initial_state.shape[1] != 7:
        raise ValueError(f"initial_state must be (B, 7); got {initial_state.shape}")
    if reference.shape != (len(initial_state), STEPS + 1, 3):
        raise ValueError(f"reference must be (B, {STEPS + 1}, 3); got {reference.shape}")
    states = np.zeros((len(initial_state), STEPS + 1, NUM_STATES))
    states[:, 0, :7] = initial_state  # steering, steering rate, yaw rate and yaw acceleration start at 0
    speed, curvature = reference_profiles(reference)
    for i in range(STEPS):
        accel, steer_rate = lqr_command(states[:, i], reference, speed, curvature, i)
        states[:, i + 1] = bicycle_step(states[:, i], accel, steer_rate)
    return states


def simulate_plans(initial_state: np.ndarray, poses: np.ndarray, interval: float = 0.5, start_us=None) -> np.ndarray:
    """``simulate(initial_state, interpolate_plan(initial_state, poses, interval, start_us))``."""
    return simulate(initial_state, interpolate_plan(initial_state, poses, interval, start_us))


def footprint(states: np.ndarray) -> np.ndarray:
    """Ego corners and centre (..., 5, 2): front-left, rear-left, rear-right, front-right, centre."""
    x, y, h = states[..., X], states[..., Y], states[..., HEADING]
    c, s = np.cos(h), np.sin(h)
    cx, cy = x + REAR_TO_CENTER * c, y + REAR_TO_CENTER * s
    half_l, half_w = LENGTH / 2, WIDTH / 2
    offsets = [(half_l, half_w), (-half_l, half_w), (-half_l, -half_w), (half_l, -half_w), (0.0, 0.0)]
    return np.stack([np.stack([cx + lo * c - la * s, cy + lo * s + la * c], -1) for lo, la in offsets], -2)
