"""Sec. 4.1.1: anchor snapshots, the accelerometer's grade during stable driving."""

from __future__ import annotations

import numpy as np

from app.estimation.params import AnchorParams
from app.estimation.preprocess import lowpass_slow


def jerk(accel_mps2: np.ndarray, rate_hz: float, cutoff_hz: float = 0.5) -> np.ndarray:
    """Rate of change of the longitudinal acceleration (m/s^3), smoothed before differencing."""
    return np.gradient(lowpass_slow(accel_mps2, cutoff_hz, rate_hz), 1.0 / rate_hz)


def stable_mask(
    accel_mps2: np.ndarray,
    jerk_mps3: np.ndarray,
    speed_mps: np.ndarray,
    yaw_rate_rps: np.ndarray,
    params: AnchorParams,
) -> np.ndarray:
    """Samples whose vehicle dynamics are stable: |a| < acc_thresh and |jerk| < jerk_thresh
    (the paper's two metrics), plus |yaw rate| < max_yaw_rate_rps (lateral compensation is only
    as good as the speed; infinite by default disables it)."""
    ok = (np.abs(accel_mps2) < params.acc_thresh_mps2) & (
        np.abs(jerk_mps3) < params.jerk_thresh_mps3
    )
    ok &= speed_mps >= params.min_speed_mps
    ok &= np.abs(yaw_rate_rps) < params.max_yaw_rate_rps
    return ok
