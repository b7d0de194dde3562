"""Sec. 3.2: vehicle pitch from the gyroscope (Eq. 1) and from the accelerometer (Eq. 2-5).

Frames: vehicle x right, y forward, z up (the paper's X_c, Y_c, Z_c). Pitch > 0 nose up; roll
> 0 right side down.

Eq. 1 integrates the pitch rate. A rolled car that turns sees part of its yaw rate on its
pitch axis (a 90 deg turn with 1.5 deg of roll would add 2.4 deg of spurious pitch), so the pitch
rate is taken from the Euler-angle kinematics, dP/dt = w_x cos R + w_z sin R, with the roll R
from a complementary filter (accelerometer roll with lateral compensation, gyro roll rate).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.estimation.preprocess import (
    block_means,
    lowpass,
    lowpass_slow,
    weighted_lowpass_slow,
)

GRAVITY_MPS2 = 9.80665


@dataclass
class VehicleSignals:
    """Signals in the vehicle frame on the uniform timeline (n samples).

    f : (n, 3) specific force, m/s^2. w : (n, 3) bias-corrected angular rate, rad/s.
    speed_mps, accel_mps2 : longitudinal speed and acceleration (OBD-II or GNSS).
    lateral_mps2 : Eq. 3's lateral acceleration, V * yaw rate, > 0 to the right.
    """

    t_s: np.ndarray
    rate_hz: float
    f: np.ndarray
    w: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    lateral_mps2: np.ndarray
    stationary: np.ndarray


def _rotate(v: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """rotation @ v for every row of v (n, 3): one (n, 3) @ (3, 3) product (a quarter of the
    time of the nine column products it replaces; the same values to an ulp)."""
    return v @ rotation.T


def to_vehicle_frame(
    t_s: np.ndarray,
    rate_hz: float,
    acc: np.ndarray,
    gyro: np.ndarray,
    vehicle_gyro_bias: np.ndarray,
    rotation: np.ndarray,
    speed_mps: np.ndarray,
    accel_mps2: np.ndarray,
    stationary: np.ndarray,
) -> VehicleSignals:
    f = _rotate(acc, rotation)
    w = _rotate(gyro, rotation)
    w -= vehicle_gyro_bias
    # zero-rate update: a stationary vehicle does not rotate
    w[stationary] = 0.0
    yaw_rate = -w[:, 2]  # heading rate, clockwise positive
    lateral = speed_mps * yaw_rate  # Eq. 3
    return VehicleSignals(t_s, rate_hz, f, w, speed_mps, accel_mps2, lateral, stationary)


def roll_estimate(
    sig: VehicleSignals,
    time_constant_s: float = 2.0,
    speed_sigma_mps: float = 0.0,
    acc_roll_sigma_deg: float = 0.2,
) -> np.ndarray:
    """Body roll (rad): accelerometer roll (lateral acceleration removed) at low frequency,
    integrated gyro roll rate at high frequency.

    The accelerometer's roll is only as good as Eq. 3's lateral term V * yaw rate: a speed
    error dV is a roll error dV * yaw rate / g, and through Eq. 1's roll coupling a pitch error
    growing as (roll error) * (heading turned). With `speed_sigma_mps` > 0 (ours) each sample's
    accelerometer roll is weighted by 1 / (sigma_acc^2 + (speed_sigma * yaw rate / g)^2) in the
    low-pass (a normalised convolution): in a tight turn at walking pace (GNSS speed off by
    0.1-0.3 m/s, 0.5 rad/s of yaw rate) the roll comes from the gyro, its level from the
    straight driving either side.
    """
    acc_roll = np.arctan2(-(sig.f[:, 0] - sig.lateral_mps2), sig.f[:, 2])
    gyro_roll = integrate(sig.w[:, 1], sig.rate_hz)
    cutoff = 1.0 / (2 * np.pi * time_constant_s)
    if speed_sigma_mps <= 0:
        return gyro_roll + lowpass_slow(acc_roll - gyro_roll, cutoff, sig.rate_hz)
    # (speed_sigma * yaw rate / g) / sigma_acc, squared: the lateral term's roll error relative
    # to the accelerometer roll's own
    ratio = sig.w[:, 2] * (speed_sigma_mps / (GRAVITY_MPS2 * np.radians(acc_roll_sigma_deg)))
    weight = 1.0 / (1.0 + ratio * ratio)
    return gyro_roll + weighted_lowpass_slow(acc_roll - gyro_roll, weight, cutoff, sig.rate_hz)


def gyro_pitch(sig: VehicleSignals, roll_rad: np.ndarray) -> np.ndarray:
    """Eq. 1 with roll coupling: integrated pitch (deg) from the first sample (arbitrary level)."""
    rate = sig.w[:, 0] * np.cos(roll_rad) + sig.w[:, 2] * np.sin(roll_rad)
    return np.degrees(integrate(rate, sig.rate_hz))


def integrate(rate: np.ndarray, rate_hz: float) -> np.ndarray:
    """(n,) trapezoidal running integral of (n,) samples at `rate_hz`, 0 at the first sample
    (a plain cumulative sum runs half a sample ahead: 10 ms at 50 Hz)."""
    out = np.empty(rate.size)
    out[0] = 0.0
    np.cumsum(0.5 * (rate[1:] + rate[:-1]), out=out[1:])
    return out / rate_hz


def accel_pitch(sig: VehicleSignals) -> np.ndarray:
    """Eq. 2-5: pitch (deg) of the gravity vector left after removing the longitudinal
    (Eq. 2) and lateral (Eq. 3) accelerations (Eq. 4), in the y_u-z_u plane (Eq. 5)."""
    gx = sig.f[:, 0] - sig.lateral_mps2
    gy = sig.f[:, 1] - sig.accel_mps2
    gz = sig.f[:, 2]
    # |(gx, gz)| as sqrt(gx^2 + gz^2): np.hypot's overflow-safe libm call is 4x slower, and
    # specific forces of ~10 m/s^2 are far from overflow (the same to an ulp)
    across = gx * gx
    across += gz * gz
    np.sqrt(across, out=across)
    return np.degrees(np.arctan2(gy, across, out=across), out=across)


def fused_acceleration(
    sig: VehicleSignals,
    gyro_pitch_deg: np.ndarray,
    cutoff_hz: float,
    lowpass_hz: float,
) -> np.ndarray:
    """Longitudinal acceleration (m/s^2) from the accelerometer, anchored to the speed's.

    The forward specific force is f_y = a + g sin(P), P the body's pitch (road grade plus dive
    and squat), which Eq. 1 gives up to a level and a slow drift. So a = f_y - g sin(P_gyro)
    is exact at high frequency and off by g (P - P_gyro) at low frequency, where the speed's
    derivative (OBD-II or GNSS, smoothed) is right; the two are joined at `cutoff_hz`:

        a_fused = a_imu - LP(a_imu - a_speed),   a_imu = f_y - g sin(P_gyro)

    with a zero-phase low-pass LP, then low-passed at `lowpass_hz` (vibration) and zero
    while stationary. Not in the paper, whose a (Eq. 2) is the speed's derivative: from GNSS
    speed (1 Hz, smoothed at 0.2 Hz) that smears every stop and start over seconds.

    gyro_pitch_deg : (n,) Eq. 1's pitch (deg, arbitrary level), dive and squat still in it.
    Returns (n,) m/s^2.
    """
    # computed on block means at about 10x `lowpass_hz` (the boxcar is the anti-alias filter,
    # as in `lowpass_slow`) and interpolated back at the block centres: zero phase, and a
    # tenth of the work of filtering every 200 Hz sample
    n = sig.t_s.size
    factor = max(int(sig.rate_hz // (10.0 * lowpass_hz)), 1)
    m = n // factor
    if m < 64:
        factor, m = 1, n
    k = m * factor

    def blocks(x: np.ndarray) -> np.ndarray:
        return block_means(np.asarray(x[:k], dtype=float), factor)

    rate = sig.rate_hz / factor
    a_imu = blocks(sig.f[:, 1]) - GRAVITY_MPS2 * np.sin(np.radians(blocks(gyro_pitch_deg)))
    fused = a_imu - lowpass_slow(a_imu - blocks(sig.accel_mps2), cutoff_hz, rate)
    fused = lowpass(fused, lowpass_hz, rate)
    if factor > 1:
        centres = (np.arange(m) + 0.5) * factor - 0.5
        fused = np.interp(np.arange(n, dtype=float), centres, fused)
    fused = np.asarray(fused, dtype=float)
    fused[sig.stationary] = 0.0
    return fused
