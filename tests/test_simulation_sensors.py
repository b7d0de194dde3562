"""The simulator's sensor error models have the statistics docs/simulator.md and
app/simulation/scenarios.py state: noise densities, bias bounds, drift, GNSS error, OBD-II.

Each test feeds a sensor model a known motion (at rest, or constant speed or acceleration) and
measures its output's errors. Fixed seeds; tolerances are a few standard errors of each
estimate, so a wrong model fails and a changed random stream does not.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy import signal

from app.simulation.scenarios import PHONES, VEHICLES, FleetConfig
from app.simulation.sensors import _ou, gnss, obd, phone_imu
from app.simulation.vehicle import Kinematics
from app.trips.model import GRAVITY_MPS2

FLEET = FleetConfig()
PHONE = PHONES["mpu6500-class"]
UG_MPS2 = 1e-6 * GRAVITY_MPS2  # one micro-g in m/s^2


def _kinematics(
    duration_s: float,
    rate_hz: float,
    *,
    specific_force_mps2: tuple[float, float, float] = (0.0, 0.0, GRAVITY_MPS2),
    speed_mps: float = 0.0,
    accel_mps2: float = 0.0,
) -> Kinematics:
    """Straight north along the y axis, level, phone axes = world axes."""
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    n = t.size
    s = speed_mps * t + 0.5 * accel_mps2 * t * t
    zeros = np.zeros(n)
    return Kinematics(
        t_s=t,
        s_m=s,
        v_mps=speed_mps + accel_mps2 * t,
        a_long_mps2=np.full(n, accel_mps2),
        xy_m=np.column_stack([zeros, s]),
        z_m=zeros,
        heading_rad=zeros,
        road_pitch_deg=zeros,
        body_pitch_deg=zeros,
        body_roll_deg=zeros,
        f_phone=np.tile(np.asarray(specific_force_mps2, float), (n, 1)),
        w_phone=np.zeros((n, 3)),
        a_lin_phone=np.zeros((n, 3)),
        r_world_phone=np.tile(np.eye(3), (n, 1, 1)),
    )


def _imu(kin: Kinematics, seed: int, phone=PHONE):
    return phone_imu(
        kin, phone, FLEET, np.random.default_rng(seed), 200.0, np.zeros(3), np.zeros(3), np.eye(3)
    )


@pytest.fixture(scope="module")
def at_rest():
    """Ten minutes of a phone lying still (gravity only)."""
    return _imu(_kinematics(600.0, 200.0), seed=1)


# --- phone IMU --------------------------------------------------------------------------


def test_accelerometer_white_noise_has_the_datasheet_density(at_rest) -> None:
    acc = at_rest.acc - at_rest.acc.mean(axis=0)  # at rest the errors are constant + noise
    sigma = PHONE.acc_noise_ug_rthz * UG_MPS2 * np.sqrt(PHONE.rate_hz / 2.0)  # over Nyquist
    # 120,000 samples: the std is known to 0.2 %
    np.testing.assert_allclose(acc.std(axis=0) / sigma, 1.0, atol=0.01)
    # flat spectrum at the density (one-sided PSD = density^2)
    f, psd = signal.welch(acc[:, 2], fs=PHONE.rate_hz, nperseg=4096)
    density_ug = np.sqrt(np.median(psd[(f > 1.0) & (f < 90.0)])) / UG_MPS2
    assert density_ug == pytest.approx(PHONE.acc_noise_ug_rthz, rel=0.03)
    # white: successive samples are uncorrelated
    assert abs(np.corrcoef(acc[:-1, 0], acc[1:, 0])[0, 1]) < 0.02


def test_gyroscope_white_noise_has_the_datasheet_density(at_rest) -> None:
    sigma = np.radians(PHONE.gyro_noise_dps_rthz) * np.sqrt(PHONE.rate_hz / 2.0)
    # the bias drifts over minutes: the noise is what changes from one sample to the next
    step = np.diff(at_rest.gyro, axis=0)
    np.testing.assert_allclose(step.std(axis=0) / np.sqrt(2.0) / sigma, 1.0, atol=0.01)


def test_accelerometer_bias_is_uniform_within_its_bound() -> None:
    # in free fall the accelerometer reads its bias (scale and cross-axis errors multiply 0)
    free_fall = _kinematics(5.0, 200.0, specific_force_mps2=(0.0, 0.0, 0.0))
    bias = np.array([_imu(free_fall, seed=100 + k).acc.mean(axis=0) for k in range(150)])
    bound = PHONE.acc_bias_mps2
    mean_noise = PHONE.acc_noise_ug_rthz * UG_MPS2 * np.sqrt(PHONE.rate_hz / 2.0) / np.sqrt(1000)
    assert np.abs(bias).max() <= bound + 4 * mean_noise
    # uniform on [-b, b]: std b / sqrt(3) (450 draws: known to ~4 %), and it fills the range
    assert bias.std() * np.sqrt(3.0) / bound == pytest.approx(1.0, abs=0.1)
    assert np.abs(bias).max() > 0.9 * bound


def test_gyroscope_turn_on_bias_and_drift_stay_within_their_bounds(at_rest) -> None:
    bias_dps = at_rest.gyro_bias_dps  # the truth the model adds, deg/s
    turn_on = bias_dps[0]  # the drift is zero at switch-on (what the first stop measures)
    assert np.abs(turn_on).max() <= PHONE.gyro_turn_on_bias_dps
    drift = bias_dps - turn_on
    assert np.abs(drift).max() <= FLEET.gyro_drift_dps + 1e-12  # Sec. 3.3: up to 0.2 deg/s
    assert np.abs(drift).max() > 0.25 * FLEET.gyro_drift_dps  # and it does wander
    # the wander is an OU process of std 0.45 * bound and correlation time gyro_drift_tau_s:
    # its changes over a second have std sigma * sqrt(2 (1 - e^(-1 / tau))); it is drawn on a
    # 1 s grid from the first sample (and interpolated), so it is read on that grid
    sigma, tau = 0.45 * FLEET.gyro_drift_dps, FLEET.gyro_drift_tau_s
    t = at_rest.t_s
    on_grid = np.searchsorted(t, t[0] + np.arange(100.0, 590.0))
    per_second = np.diff(drift[on_grid], axis=0)
    expected = sigma * np.sqrt(2.0 * (1.0 - np.exp(-1.0 / tau)))
    assert per_second.std() == pytest.approx(expected, rel=0.1)
    # and the gyroscope reads it (plus the white noise)
    np.testing.assert_allclose(
        at_rest.gyro.mean(axis=0), np.radians(bias_dps.mean(axis=0)), atol=2e-5
    )


def test_imu_timestamps_have_the_stated_jitter_and_dropouts(at_rest) -> None:
    t = at_rest.t_s
    rate = PHONE.rate_hz
    assert np.median(np.diff(t)) == pytest.approx(1.0 / rate, rel=1e-3)
    off_grid_s = (t * rate - np.round(t * rate)) / rate
    assert off_grid_s.std() == pytest.approx(PHONE.timestamp_jitter_s, rel=0.03)
    dropped = 1.0 - t.size / (600.0 * rate)
    assert 0.0005 < dropped < 0.0015  # 0.1 % dropped samples
    assert (np.diff(t) > 0).all()


# --- the Ornstein-Uhlenbeck process behind the gyro drift and the GNSS error --------------


def test_ornstein_uhlenbeck_has_its_std_and_correlation_time() -> None:
    sigma, tau = 2.0, 30.0
    x = _ou(np.random.default_rng(3), np.arange(0.0, 200_000.0, 1.0), sigma, tau)
    # ~3,300 correlation times: std known to ~1.2 %, correlations to ~0.02
    assert x.std() == pytest.approx(sigma, rel=0.04)
    for lag, expected in ((1, np.exp(-1 / tau)), (30, np.exp(-1.0)), (90, np.exp(-3.0))):
        assert np.corrcoef(x[:-lag], x[lag:])[0, 1] == pytest.approx(expected, abs=0.05)


# --- GNSS -------------------------------------------------------------------------------


def test_gnss_position_error_is_correlated_plus_white() -> None:
    sigma, tau, white = 3.0, 60.0, FLEET.gps_white_m
    fleet = replace(FLEET, gps_sigma_m=(sigma, sigma), gps_tau_s=(tau, tau))
    g = gnss(_kinematics(100_000.0, 1.0), fleet, np.random.default_rng(4), None)
    assert np.median(np.diff(g.t_s)) == pytest.approx(1.0)
    for err in (g.x_m, g.y_m):  # the phone is at the origin: the fix is the error
        assert err.std() == pytest.approx(np.hypot(sigma, white), rel=0.05)
        # correlated part at one tau: sigma^2 / (sigma^2 + white^2) / e
        corr = np.corrcoef(err[:-60], err[60:])[0, 1]
        assert corr == pytest.approx(sigma**2 / (sigma**2 + white**2) / np.e, abs=0.05)
        # fix-to-fix changes: mostly the white part, 2 w^2 + 2 sigma^2 (1 - e^(-1/tau))
        expected = 2 * white**2 + 2 * sigma**2 * (1 - np.exp(-1.0 / tau))
        assert np.var(np.diff(err)) == pytest.approx(expected, rel=0.05)
    assert (g.accuracy_m >= 2.0).all() and (g.accuracy_m <= 30.0).all()


def test_gnss_speed_course_and_the_overpass() -> None:
    kin = _kinematics(2_000.0, 10.0, speed_mps=15.0)
    g = gnss(kin, FLEET, np.random.default_rng(5), outage_xy=np.array([0.0, 15_000.0]))
    e = g.speed_mps - 15.0
    robust_sd = 1.4826 * np.median(np.abs(e - np.median(e)))
    assert abs(np.median(e)) < 0.02
    assert 0.12 * 0.9 <= robust_sd <= 0.3 * 1.1  # Doppler noise 0.12-0.3 m/s per trip
    assert np.median(np.abs(((g.bearing_deg + 180.0) % 360.0) - 180.0)) < 1.0  # due north
    # no fix under the deck (within 14 m of the overpass), fixes before and after it; the
    # true position of a fix is 15 m/s * (t - latency), latency 0.05-0.25 s: +-1.5 m
    fix_y = 15.0 * (g.t_s - 0.15)
    assert not (np.abs(fix_y - 15_000.0) < 14.0 - 1.5).any()
    assert (fix_y < 15_000.0 - 20.0).any() and (fix_y > 15_000.0 + 20.0).any()


# --- OBD-II -----------------------------------------------------------------------------


def test_obd_speed_is_whole_kmh_late_by_its_latency() -> None:
    latency = 0.25
    fleet = replace(FLEET, obd_latency_s=(latency, latency), obd_clock_offset_s=0.0)
    vehicle = replace(VEHICLES[0], tyre_scale_error=0.0)
    accel = 1.0
    o = obd(_kinematics(30.0, 200.0, accel_mps2=accel), vehicle, fleet, np.random.default_rng(6))
    kmh = o.speed_mps * 3.6
    assert np.max(np.abs(kmh - np.round(kmh))) < 1e-9  # PID 0x0D: integer km/h
    assert o.latency_s == latency and o.clock_offset_s == 0.0
    # speed = accel * (t - latency), rounded: t - v / accel averages to the latency
    moving = (o.speed_mps > 1.0) & (o.speed_mps < 28.0)
    assert np.mean(o.t_s[moving] - o.speed_mps[moving] / accel) == pytest.approx(latency, abs=0.02)


def test_obd_polling_dropouts_scale_and_clock_offset() -> None:
    fleet = replace(FLEET, obd_clock_offset_s=1.5)
    vehicle = VEHICLES[2]  # tyre scale error +1.5 %
    o = obd(_kinematics(3_000.0, 20.0, speed_mps=20.0), vehicle, fleet, np.random.default_rng(7))
    expected = 3_000.0 * FLEET.obd_rate_hz
    assert 1.0 - o.t_s.size / expected == pytest.approx(0.02, abs=0.006)  # 2 % dropouts
    assert np.median(np.diff(o.t_s)) == pytest.approx(1.0 / FLEET.obd_rate_hz, rel=0.05)
    # on the dongle's clock (stamps minus its offset) the polls sit on the 10 Hz grid, 15 ms
    # of jitter off it
    assert 0.0 < abs(o.clock_offset_s) <= 1.5
    polls = (o.t_s - o.clock_offset_s) * FLEET.obd_rate_hz
    assert np.std(polls - np.round(polls)) / FLEET.obd_rate_hz == pytest.approx(0.015, rel=0.05)
    true_kmh = 20.0 * (1.0 + vehicle.tyre_scale_error) * 3.6
    assert np.median(o.speed_mps * 3.6) == pytest.approx(np.round(true_kmh))
