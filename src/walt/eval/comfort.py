"""Comfort checks of the PDM score on simulated states: C (v1.1), HC (v2, on history-padded states), EC.

Signals are Savitzky-Golay filtered (scipy, ``mode="interp"``) and rounded to 8 decimals, as navsim
does; a check passes when every sample lies strictly inside its bounds. Window lengths are capped
at the sequence length.
"""

from __future__ import annotations

import numpy as np

from walt.eval.simulate import AX, AY, DT, HEADING, YAW_ACC, YAW_RATE
from walt.vehicle import REAR_TO_CENTER

DECIMALS = 8
CHECKS = ("lon_acceleration", "lat_acceleration", "jerk_magnitude", "lon_jerk", "yaw_acceleration", "yaw_rate")
BOUNDS = {  # open intervals
    "lon_acceleration": (-4.05, 2.40),
    "lat_acceleration": (-4.89, 4.89),
    "jerk_magnitude": (-8.37, 8.37),
    "lon_jerk": (-4.13, 4.13),
    "yaw_acceleration": (-1.93, 1.93),
    "yaw_rate": (-0.95, 0.95),
}
# (acceleration window, jerk derivative window) per evaluator version
WINDOWS = {"v1": (41, 41), "v2": (8, 15)}
SMOOTH_WINDOW = 8  # the acceleration smoothing inside the jerk signals (both versions)
YAW_WINDOW = 5
EC_THRESHOLDS = {"acceleration": 0.7, "jerk": 0.5, "yaw_rate": 0.1, "yaw_acceleration": 0.1}


def phase_unwrap(headings: np.ndarray) -> np.ndarray:
    """Remove 2 pi jumps along the last axis: ``h - 2 pi cumsum(round(diff / 2 pi))``."""
    jumps = np.zeros_like(headings)
    jumps[..., 1:] = np.cumsum(np.round(np.diff(headings, axis=-1) / (2 * np.pi)), axis=-1)
    return headings - 2 * np.pi * jumps


def _savgol(*args, **kwargs) -> np.ndarray:
    from scipy.signal import savgol_filter  # on first use: scipy.signal takes over a second to import

    return savgol_filter(*args, **kwargs)


def _smooth(signal: np.ndarray, window: int, poly: int = 2) -> np.ndarray:
    return np.round(_savgol(signal, min(window, signal.shape[-1]), poly, axis=-1), DECIMALS)


def _derivative(signal: np.ndarray, window: int, poly: int, deriv: int, dt: float = DT) -> np.ndarray:
    window = min(window, signal.shape[-1])
    if poly >= window:
        raise ValueError(f"a Savitzky-Golay window of {window} samples cannot fit a degree-{poly} polynomial")
    return np.round(_savgol(signal, window, poly, deriv=deriv, delta=dt, axis=-1), DECIMALS)


def _jerk(acceleration: np.ndarray, window: int) -> np.ndarray:
    return _derivative(_smooth(acceleration, SMOOTH_WINDOW), window, 2, 1)


def _yaw_rate(states: np.ndarray) -> np.ndarray:
    return _derivative(phase_unwrap(states[..., HEADING]), YAW_WINDOW, 2, 1)


def _yaw_acceleration(states: np.ndarray, poly: int = 3) -> np.ndarray:
    return _derivative(phase_unwrap(states[..., HEADING]), YAW_WINDOW, poly, 2)


def comfort_signals(states: np.ndarray, version: str = "v2") -> dict[str, np.ndarray]:
    """The six signals (B, T) of navsim's comfort checks on states (B, T, 11) at 0.1 s."""
    if version not in WINDOWS:
        raise ValueError(f"unknown evaluator version {version!r}; expected 'v1' or 'v2'")
    acc_window, jerk_window = WINDOWS[version]
    ax, ay = states[..., AX], states[..., AY]
    ax_lon = ax  # v2 shifts the longitudinal acceleration from the rear axle to the centre
    if version == "v2":
        ax_lon = ax + REAR_TO_CENTER * (states[..., YAW_RATE] ** 2 + states[..., YAW_ACC])
    return {
        "lon_acceleration": _smooth(ax_lon, acc_window),
        "lat_acceleration": _smooth(ay, acc_window),
        "jerk_magnitude": _jerk(np.hypot(ax, ay), jerk_window),
        "lon_jerk": _jerk(ax_lon, jerk_window),
        "yaw_acceleration": _yaw_acceleration(states),
        "yaw_rate": _yaw_rate(states),
    }


def comfort(states: np.ndarray, version: str = "v2") -> np.ndarray:
    """(B, 6) bool: does each check pass (order of ``CHECKS``)? ``version="v1"`` uses the v1.1
    windows (one quadratic fit over the 4 s), ``"v2"`` those of the v2 history comfort."""
    states = np.asarray(states, dtype=np.float64)
    signals = comfort_signals(states, version)
    return np.stack(
        [((signals[c] > BOUNDS[c][0]) & (signals[c] < BOUNDS[c][1])).all(-1) for c in CHECKS],
        axis=-1,
    )


def extended_comfort(current: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """(B,) bool: two plans' simulated states (B, T, 11), cut to the same absolute times, agree.

    RMS over time of the difference of acceleration magnitude, jerk magnitude, yaw rate and yaw
    acceleration, each against navsim's thresholds (0.7, 0.5, 0.1, 0.1).
    """
    current, previous = np.asarray(current, dtype=np.float64), np.asarray(previous, dtype=np.float64)
    if current.shape != previous.shape:
        raise ValueError(f"the two state arrays must cover the same times; got {current.shape} and {previous.shape}")

    def features(s: np.ndarray) -> dict[str, np.ndarray]:
        magnitude = np.hypot(s[..., AX], s[..., AY])
        return {
            "acceleration": _smooth(magnitude, SMOOTH_WINDOW),
            "jerk": _jerk(magnitude, WINDOWS["v2"][1]),
            "yaw_rate": _yaw_rate(s),
            "yaw_acceleration": _yaw_acceleration(s, poly=2),
        }

    a, b = features(current), features(previous)
    ok = [np.sqrt(np.mean((a[k] - b[k]) ** 2, axis=-1)) <= EC_THRESHOLDS[k] for k in EC_THRESHOLDS]
    return np.all(ok, axis=0)
