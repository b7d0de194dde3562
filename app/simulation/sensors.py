"""Sensor error models: phone accelerometer, gyroscope and magnetometer, GNSS, OBD-II speed.

Each model is documented in docs/simulator.md with its source. In short:
- accelerometer: scale and cross-axis errors, residual bias, white noise at the datasheet
  density, 16-bit quantisation; errors therefore grow with acceleration.
- gyroscope: turn-on bias (estimated by the stationary calibration), an in-run drift bounded by
  +-0.2 deg/s that wanders (Ornstein-Uhlenbeck) and ramps (temperature) within a trip and
  differs between trips (Sec. 3.3, Fig. 4c), g-sensitivity, scale/cross-axis errors, white noise.
- GNSS: 1 Hz fixes with metres of Gauss-Markov correlated error, an outage and multipath under
  the overpass, Doppler speed, course, reported accuracy, reception latency.
- OBD-II: ~10 Hz polling with jitter and dropouts, integer km/h (PID 0x0D), ECU + Bluetooth
  latency, tyre scale error, and a clock offset between the dongle's and the phone's stamps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.simulation.scenarios import FleetConfig, PhoneModel, VehicleModel
from app.simulation.vehicle import Kinematics
from app.trips.model import GRAVITY_MPS2


def _ou(rng: np.random.Generator, t: np.ndarray, sigma: float, tau: float) -> np.ndarray:
    """Ornstein-Uhlenbeck process with stationary std `sigma` and correlation time `tau`."""
    x = np.empty(t.size)
    x[0] = rng.normal(0.0, sigma)
    dt = np.diff(t)
    phi = np.exp(-dt / tau)
    q = sigma * np.sqrt(1.0 - phi**2)
    e = rng.standard_normal(t.size - 1)
    for i in range(t.size - 1):
        x[i + 1] = phi[i] * x[i] + q[i] * e[i]
    return x


def _ou_fast(
    rng: np.random.Generator, t: np.ndarray, sigma: float, tau: float, coarse_dt: float = 1.0
) -> np.ndarray:
    """OU process evaluated on a coarse grid and interpolated (for slow processes)."""
    tc = np.arange(t[0], t[-1] + coarse_dt, coarse_dt)
    xc = _ou(rng, tc, sigma, tau)
    return np.interp(t, tc, xc)


def _misalignment(rng: np.random.Generator, scale: float, cross: float) -> np.ndarray:
    m = np.eye(3) + np.diag(rng.uniform(-scale, scale, 3))
    off = rng.uniform(-cross, cross, (3, 3))
    np.fill_diagonal(off, 0.0)
    return m + off


@dataclass
class PhoneStreams:
    t_s: np.ndarray
    acc: np.ndarray
    gyro: np.ndarray
    mag_t_s: np.ndarray
    mag: np.ndarray
    gyro_bias_dps: np.ndarray  # (n, 3) truth, for diagnostics


def phone_imu(
    kin: Kinematics,
    phone: PhoneModel,
    fleet: FleetConfig,
    rng: np.random.Generator,
    sim_rate_hz: float,
    mag_field_world_ut: np.ndarray,
    car_hard_iron_ut: np.ndarray,
    r_body_phone: np.ndarray,
) -> PhoneStreams:
    """Sample the ideal phone signals at the phone's rate and add its errors."""
    t_sim = kin.t_s
    rate = phone.rate_hz
    t = np.arange(t_sim[0], t_sim[-1], 1.0 / rate)
    t = t + rng.normal(0.0, phone.timestamp_jitter_s, t.size)
    t = np.sort(np.clip(t, t_sim[0], t_sim[-1]))
    t = t[np.concatenate(([True], np.diff(t) > 1e-5))]
    # a few dropped samples (a busy phone)
    keep = rng.uniform(size=t.size) > 0.001
    t = t[keep]

    def at(x: np.ndarray) -> np.ndarray:
        return np.column_stack([np.interp(t, t_sim, x[:, k]) for k in range(x.shape[1])])

    f = at(kin.f_phone)
    w = at(kin.w_phone)
    a_lin = at(kin.a_lin_phone)
    n = t.size
    # accelerometer
    m_a = _misalignment(rng, phone.acc_scale, phone.acc_cross_axis)
    b_a = rng.uniform(-phone.acc_bias_mps2, phone.acc_bias_mps2, 3)
    sigma_a = phone.acc_noise_ug_rthz * 1e-6 * GRAVITY_MPS2 * np.sqrt(rate / 2.0)
    acc = f @ m_a.T + b_a + rng.normal(0.0, sigma_a, (n, 3))
    lsb = 2 * 8 * GRAVITY_MPS2 / 65536.0  # 16 bit at +-8 g
    acc = np.round(acc / lsb) * lsb
    # gyroscope
    m_g = _misalignment(rng, phone.gyro_scale, phone.gyro_cross_axis)
    b0 = rng.uniform(-phone.gyro_turn_on_bias_dps, phone.gyro_turn_on_bias_dps, 3)
    drift = np.zeros((n, 3))
    bound = fleet.gyro_drift_dps
    duration = t[-1] - t[0]
    for k in range(3):
        wander = _ou_fast(rng, t, 0.45 * bound, fleet.gyro_drift_tau_s)
        ramp = rng.uniform(-0.5, 0.5) * bound * (t - t[0]) / max(duration, 1.0)
        d = wander + ramp
        d = d - d[0] * np.exp(-(t - t[0]) / 30.0)  # turn-on bias is what the first stop sees
        drift[:, k] = np.clip(d, -bound, bound)
    g_sens = rng.uniform(-1, 1, (3, 3)) * phone.gyro_g_sensitivity_dps_per_g / GRAVITY_MPS2
    bias_dps = b0 + drift + a_lin @ g_sens.T
    sigma_g = np.radians(phone.gyro_noise_dps_rthz) * np.sqrt(rate / 2.0)
    gyro = w @ m_g.T + np.radians(bias_dps) + rng.normal(0.0, sigma_g, (n, 3))
    # magnetometer at 50 Hz: Earth field + the car's hard iron, in phone axes, plus noise
    t_m = np.arange(t_sim[0], t_sim[-1], 1.0 / 50.0)
    r_wp = kin.r_world_phone
    idx = np.clip(np.searchsorted(t_sim, t_m), 0, t_sim.size - 1)
    b_earth = np.einsum("nji,j->ni", r_wp[idx], mag_field_world_ut)
    b_car = r_body_phone.T @ car_hard_iron_ut
    mag = b_earth + b_car + rng.normal(0.0, phone.mag_noise_ut, (t_m.size, 3))
    return PhoneStreams(t, acc, gyro, t_m, mag, bias_dps)


@dataclass
class GnssStream:
    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    speed_mps: np.ndarray
    bearing_deg: np.ndarray
    accuracy_m: np.ndarray
    altitude_m: np.ndarray  # the legacy altitude error (fleet.generate replaces it: heights.py)
    latency_s: float = 0.0  # fix time minus the time of the position it reports


def gnss(
    kin: Kinematics, fleet: FleetConfig, rng: np.random.Generator, outage_xy: np.ndarray | None
) -> GnssStream:
    """1 Hz fixes with correlated error; outage and multipath near `outage_xy` (the overpass)."""
    t_sim = kin.t_s
    t = np.arange(np.ceil(t_sim[0]) + rng.uniform(0, 1), t_sim[-1], 1.0)
    latency = rng.uniform(0.05, 0.25)
    t_true = t - latency
    sigma = rng.uniform(*fleet.gps_sigma_m)
    tau = rng.uniform(*fleet.gps_tau_s)
    ex = _ou(rng, t, sigma, tau) + rng.normal(0.0, fleet.gps_white_m, t.size)
    ey = _ou(rng, t, sigma, tau) + rng.normal(0.0, fleet.gps_white_m, t.size)
    x = np.interp(t_true, t_sim, kin.xy_m[:, 0])
    y = np.interp(t_true, t_sim, kin.xy_m[:, 1])
    keep = np.ones(t.size, dtype=bool)
    if outage_xy is not None:
        d = np.hypot(x - outage_xy[0], y - outage_xy[1])
        keep &= d > 14.0  # no sky under the deck
        near = d < 60.0
        ex[near] += rng.normal(0.0, 4.0, near.sum())  # multipath next to the structure
        ey[near] += rng.normal(0.0, 4.0, near.sum())
    v = np.interp(t_true, t_sim, kin.v_mps)
    hd = np.degrees(np.interp(t_true, t_sim, np.unwrap(kin.heading_rad))) % 360.0
    # Doppler speed: phones in cars report 0.1-0.3 m/s of noise (the antenna sits behind metal
    # and glass), with the odd multipath outlier
    speed_sigma = rng.uniform(0.12, 0.3)
    speed = v + rng.normal(0.0, speed_sigma, t.size)
    outlier = rng.uniform(size=t.size) < 0.01
    speed[outlier] += rng.normal(0.0, 1.5, int(outlier.sum()))
    speed = np.abs(speed)
    slow = v < 0.3
    speed[slow] = np.abs(rng.normal(0.0, 0.12, slow.sum()))
    bearing = (hd + rng.normal(0.0, 1.5, t.size) / np.maximum(v, 0.5) * 5.0) % 360.0
    bearing[v < 1.0] = np.nan  # phones report no course when not moving
    accuracy = np.clip(sigma * 1.6 + rng.normal(0.0, 0.8, t.size), 2.0, 30.0)
    alt = np.interp(t_true, t_sim, kin.z_m) + _ou(rng, t, 5.0, 120.0) - 34.0  # geoid separation
    return GnssStream(
        t[keep],
        (x + ex)[keep],
        (y + ey)[keep],
        speed[keep],
        bearing[keep],
        accuracy[keep],
        alt[keep],
        latency,
    )


@dataclass
class ObdStream:
    t_s: np.ndarray
    speed_mps: np.ndarray
    latency_s: float
    clock_offset_s: float


def obd(
    kin: Kinematics, vehicle: VehicleModel, fleet: FleetConfig, rng: np.random.Generator
) -> ObdStream:
    t_sim = kin.t_s
    period = 1.0 / fleet.obd_rate_hz
    n = int((t_sim[-1] - t_sim[0]) / period)
    t = t_sim[0] + np.arange(1, n) * period + rng.normal(0.0, 0.015, n - 1)  # polling jitter
    t = np.sort(t[(t > t_sim[0]) & (t < t_sim[-1])])
    keep = rng.uniform(size=t.size) > 0.02  # Bluetooth dropouts
    t = t[keep]
    latency = rng.uniform(*fleet.obd_latency_s)
    v = np.interp(t - latency, t_sim, kin.v_mps) * (1.0 + vehicle.tyre_scale_error)
    kmh = np.round(v * 3.6)  # PID 0x0D: integer km/h
    offset = rng.uniform(-fleet.obd_clock_offset_s, fleet.obd_clock_offset_s)
    return ObdStream(t + offset, kmh / 3.6, latency, offset)
