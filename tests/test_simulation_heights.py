"""The simulator's height sources against reality and against themselves.

(a) `fit_height_errors` on the two real Sensor Logger drives (shared data,
`sensorlogger-1hz-baro-philly`, read in place) measures values inside the ranges the simulator
draws from: the simulator is checked against reality. (b) The same fit on a simulated drive
recovers the simulated terms. (c) The fleet writes the streams the contract names, and adding
them left every other stream bit-identical.
"""

from __future__ import annotations

import csv
import gzip
from dataclasses import replace
from datetime import datetime

import numpy as np
import pytest
from shared_data import require_shared

from app.simulation.heights import (
    BarometerModel,
    BarometerPhone,
    GnssAltitudeModel,
    barometer,
    fit_height_errors,
    gnss_altitude,
    height_from_pressure_m,
    pressure_from_height_hpa,
    to_1hz,
)
from app.simulation.vehicle import Kinematics
from app.trips.parse import parse_trip_bytes
from app.trips.write import trip_to_bytes

REAL_DRIVES = ("2023-08-09_16-37-41", "2025-06-14_21-17-02")
BARO = BarometerModel()
GNSS_ALT = GnssAltitudeModel()


def _load_real(name: str) -> dict[str, np.ndarray]:
    path = require_shared(f"sensorlogger-1hz-baro-philly/{name}.csv.gz")
    with gzip.open(path, "rt") as fh:
        rows = list(csv.DictReader(fh))
    cols = ("pressure", "altitude", "speed", "relativeAltitude", "verticalAccuracy")
    out = {k: np.array([float(r[k]) if r[k] else np.nan for r in rows]) for k in cols}
    t = np.array([datetime.fromisoformat(r["time"]).timestamp() for r in rows])
    out["t_s"] = t - t[0]
    return out


@pytest.fixture(scope="module", params=REAL_DRIVES)
def real_fit(request):
    d = _load_real(request.param)
    fit = fit_height_errors(
        d["t_s"],
        d["pressure"],
        d["altitude"],
        d["speed"],
        relative_altitude_m=d["relativeAltitude"],
        vertical_accuracy_m=d["verticalAccuracy"],
    )
    return request.param, fit


def _inside(value: float, rng: tuple[float, float]) -> bool:
    return rng[0] <= value <= rng[1]


def test_standard_atmosphere_round_trips_and_has_the_known_values() -> None:
    assert pressure_from_height_hpa(np.array([0.0]))[0] == pytest.approx(1013.25)
    # ISA: 898.76 hPa at 1,000 m, about 0.12 hPa per metre near sea level
    assert pressure_from_height_hpa(np.array([1000.0]))[0] == pytest.approx(898.76, abs=0.05)
    h = np.array([-50.0, 0.0, 123.4, 2500.0])
    back = height_from_pressure_m(pressure_from_height_hpa(h, 1002.0), 1002.0)
    np.testing.assert_allclose(back, h, atol=1e-6)


# --- (a) reality -------------------------------------------------------------------------


def test_the_real_drives_fit_inside_the_ranges_the_simulator_draws(real_fit) -> None:
    name, fit = real_fit
    assert fit.n_samples > 100, name
    # the barometer: the weather's trend, the cabin term, the noise of a 1 Hz sample
    assert _inside(fit.weather_m_per_h, BARO.weather_m_per_h), fit
    assert _inside(fit.suction_m_per_mps2, BARO.suction_m_per_mps2), fit
    assert _inside(fit.baro_noise_m, BARO.noise_m), fit
    # the GNSS altitude: what is left of GNSS minus barometer is mostly the GNSS error
    assert _inside(fit.gnss_minus_baro_sigma_m, GNSS_ALT.sigma_m), fit
    assert _inside(fit.gnss_tau_s, GNSS_ALT.tau_s), fit
    assert fit.outlier_fraction <= 3 * GNSS_ALT.outlier_fraction, fit
    assert fit.vertical_accuracy_ratio is not None
    assert _inside(fit.vertical_accuracy_ratio, GNSS_ALT.accuracy_ratio), fit
    # relativeAltitude is the phone's own conversion of the same pressure (millimetres apart):
    # it tells nothing about the noise, which is why that comes from the pressure itself
    assert fit.relative_altitude_diff_m is not None and fit.relative_altitude_diff_m < 0.01


def test_one_real_drive_has_cabin_suction_and_the_other_none() -> None:
    fits = {}
    for name in REAL_DRIVES:
        d = _load_real(name)
        fits[name] = fit_height_errors(d["t_s"], d["pressure"], d["altitude"], d["speed"])
    # the long drive (to 31 m/s): the barometer reads ~0.007 m per (m/s)^2 high, 4.5 m at 25 m/s
    assert fits[REAL_DRIVES[0]].suction_m_per_mps2 == pytest.approx(0.007, abs=0.0015)
    assert abs(fits[REAL_DRIVES[1]].suction_m_per_mps2) < 0.004
    # both drift by about 5 m/h, in opposite directions
    for f in fits.values():
        assert 3.0 < abs(f.weather_m_per_h) < 7.0


# --- (b) the simulator recovers itself -------------------------------------------------------


def _long_drive(duration_s: float = 7200.0, rate_hz: float = 10.0, seed: int = 5) -> Kinematics:
    """Two hours of stop-and-go over hills: speed 0-30 m/s in ~3 min legs, heights 100-160 m."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    legs = np.repeat(rng.uniform(0.0, 30.0, int(duration_s / 180) + 1), int(180 * rate_hz))
    legs[: int(60 * rate_hz)] = 0.0
    kernel = np.ones(int(20 * rate_hz)) / (20 * rate_hz)
    v = np.convolve(legs[: t.size], kernel, mode="same")
    s = np.cumsum(v) / rate_hz
    z = 130.0 + 20.0 * np.sin(s / 900.0) + 8.0 * np.sin(s / 210.0 + 1.0)
    n = t.size
    zeros = np.zeros(n)
    return Kinematics(
        t_s=t,
        s_m=s,
        v_mps=v,
        a_long_mps2=np.gradient(v, t),
        xy_m=np.column_stack([zeros, s]),
        z_m=z,
        heading_rad=zeros,
        road_pitch_deg=zeros,
        body_pitch_deg=zeros,
        body_roll_deg=zeros,
        f_phone=np.zeros((n, 3)),
        w_phone=np.zeros((n, 3)),
        a_lin_phone=np.zeros((n, 3)),
        r_world_phone=np.tile(np.eye(3), (n, 1, 1)),
    )


@pytest.mark.parametrize(
    ("seed", "rate_hz", "suction"), [(1, 10.0, 0.007), (2, 1.0, -0.003), (3, 25.0, 0.0)]
)
def test_fitting_a_simulated_drive_recovers_its_terms(
    seed: int, rate_hz: float, suction: float
) -> None:
    kin = _long_drive(seed=seed)
    model = replace(BARO, steps_per_h=0.0)  # steps are a separate term (see below)
    phone = BarometerPhone(rate_hz=rate_hz, noise_m=0.06, lag_s=1.0, suction_m_per_mps2=suction)
    rng = np.random.default_rng(seed)
    baro = barometer(kin, model, phone, rng, 10.0)
    fix_t = np.arange(0.5, kin.t_s[-1], 1.0)
    alt = gnss_altitude(kin, fix_t, 0.1, replace(GNSS_ALT, sigma_m=(2.0, 2.0)), rng)
    speed = np.interp(fix_t, kin.t_s, kin.v_mps) + rng.normal(0.0, 0.2, fix_t.size)
    p_1hz = to_1hz(baro.t_s, baro.pressure_hpa, fix_t)
    fit = fit_height_errors(
        fix_t, p_1hz, alt.altitude_m, speed, vertical_accuracy_m=alt.vertical_accuracy_m
    )
    truth_b, truth_g = baro.truth, alt.truth
    # tolerances: ~3 standard errors of each estimate on two hours with tau ~50 s
    assert fit.weather_m_per_h == pytest.approx(truth_b["weather_m_per_h"], abs=1.5)
    assert fit.suction_m_per_mps2 == pytest.approx(suction, abs=0.0015)
    sigma = float(np.hypot(truth_g["sigma_m"], truth_g["white_m"]))
    assert fit.gnss_minus_baro_sigma_m == pytest.approx(sigma, rel=0.25)
    assert fit.gnss_tau_s == pytest.approx(truth_g["tau_s"], rel=0.5)  # the wander adds
    # a 1 Hz mean of a faster stream has the 1 Hz noise; a 1 Hz stream is itself
    assert fit.baro_noise_m == pytest.approx(phone.noise_m, rel=0.2)
    assert fit.vertical_accuracy_ratio == pytest.approx(truth_g["accuracy_ratio"], rel=0.3)
    # the offset: ellipsoid (geoid undulation) minus the standard-atmosphere height of the
    # day's base pressure (a base pressure below 1013.25 hPa reads as a higher barometer)
    base_offset = float(height_from_pressure_m(np.array([truth_b["base_pressure_hpa"]]))[0])
    assert fit.offset_m == pytest.approx(GNSS_ALT.geoid_undulation_m - base_offset, abs=1.5)


def test_barometer_terms_have_their_drawn_sizes() -> None:
    kin = _long_drive(duration_s=36000.0, rate_hz=2.0, seed=9)
    phone = BarometerPhone(rate_hz=5.0, noise_m=0.05, lag_s=1.5, suction_m_per_mps2=0.0)
    baro = barometer(kin, BARO, phone, np.random.default_rng(3), 2.0)
    steps = baro.truth["steps"]
    # HVAC/window steps: Poisson 0.5 per hour over 10 h, 0.3-1.5 m each
    assert 1 <= len(steps) <= 12
    assert all(0.3 <= abs(s["height_m"]) <= 1.5 for s in steps)
    # the height error is the trend + wander + steps within the noise
    e = baro.height_error_m
    trend = baro.truth["weather_m_per_h"] * (baro.t_s - kin.t_s[0]) / 3600.0
    step_sum = sum(
        s["height_m"] * np.clip((baro.t_s - s["t_s"]) / BARO.step_rise_s, 0.0, 1.0) for s in steps
    )
    rest = e - trend - step_sum
    assert np.std(rest) < 1.0  # wander 0.1-0.4 m, the lag over hills, noise 0.11 m per sample
    assert _inside(baro.truth["base_pressure_hpa"], BARO.base_pressure_hpa)


def test_the_lag_delays_a_pressure_step_by_its_time_constant() -> None:
    kin = _long_drive(duration_s=120.0, rate_hz=100.0, seed=1)
    kin.z_m[:] = np.where(kin.t_s < 60.0, 100.0, 110.0)
    kin.v_mps[:] = 0.0
    model = replace(BARO, weather_m_per_h=(0.0, 0.0), wander_sigma_m=(0.0, 0.0), steps_per_h=0.0)
    phone = BarometerPhone(rate_hz=25.0, noise_m=0.0, lag_s=2.0, suction_m_per_mps2=0.0)
    baro = barometer(kin, model, phone, np.random.default_rng(0), 100.0)
    h = baro.height_error_m + np.interp(baro.t_s, kin.t_s, kin.z_m)
    at = np.interp(62.0, baro.t_s, h)  # one time constant after the step: 1 - 1/e of it
    assert at - 100.0 == pytest.approx(10.0 * (1 - np.exp(-1.0)), abs=0.3)


# --- (c) the fleet ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_world():
    from app.simulation import generate

    return generate("small", 1)


def test_the_fleet_writes_barometer_and_vertical_accuracy_that_parse(small_world) -> None:
    sim = small_world
    with_baro = [t for t in sim.trips if "barometer" in t.doc["streams"]]
    assert with_baro
    for t in sim.trips:
        trip = parse_trip_bytes(trip_to_bytes(t.doc, compress=False))
        gps = trip.gps
        assert gps.vertical_accuracy_m.size == gps.t_s.size
        assert np.all((gps.vertical_accuracy_m > 0.3) & (gps.vertical_accuracy_m < 20.0))
        truth = t.meta["gnss_altitude"]
        assert _inside(truth["sigma_m"], GNSS_ALT.sigma_m)
        if t.meta["barometer"] is None:
            assert trip.barometer is None or len(trip.barometer) == 0
            continue
        b = trip.barometer
        assert b is not None and len(b) > 50
        rate = (len(b) - 1) / (b.t_s[-1] - b.t_s[0])
        assert rate == pytest.approx(t.meta["barometer"]["rate_hz"], rel=0.05)
        # the pressure is the car's height on the day's base pressure: a few metres off
        h = height_from_pressure_m(b.pressure_hpa, t.meta["barometer"]["base_pressure_hpa"])
        z = np.interp(b.t_s, t.series["t_s"], t.series["z_m"])
        assert np.all(np.abs(h - z) < 8.0)
        # the GNSS altitude is ellipsoidal: the true height plus the geoid undulation
        z_fix = np.interp(gps.t_s, t.series["t_s"], t.series["z_m"])
        err = gps.altitude_m - z_fix - truth["geoid_undulation_m"]
        assert abs(np.median(err)) < 3 * truth["sigma_m"]


def test_barometer_fraction_decides_per_phone(small_world) -> None:
    sim = small_world
    by_device: dict[str, set[bool]] = {}
    for t in sim.trips:
        by_device.setdefault(t.doc["device_id"], set()).add("barometer" in t.doc["streams"])
    assert all(len(v) == 1 for v in by_device.values())  # a phone has one or it has none


def test_the_height_sources_leave_every_other_stream_untouched(small_world) -> None:
    from app.simulation import generate, get_scenario

    sc = get_scenario("small")
    none = generate(replace(sc, fleet=replace(sc.fleet, barometer_fraction=0.0)), 1)
    for a, b in zip(small_world.trips, none.trips, strict=True):
        assert "barometer" not in b.doc["streams"]
        for name in ("accelerometer", "gyroscope", "magnetometer", "obd_speed"):
            for k, v in a.doc["streams"][name].items():
                np.testing.assert_array_equal(v, b.doc["streams"][name][k], err_msg=name)
        for k in ("t", "lat", "lon", "speed", "bearing", "accuracy", "altitude"):
            assert list(a.doc["streams"]["gps"][k]) == list(b.doc["streams"]["gps"][k]), k


def test_the_crowd_scenario_is_what_a_crowd_gives() -> None:
    from app.simulation import get_scenario

    sc = get_scenario("crowd")
    w, f = sc.world, sc.fleet
    assert (w.terrain_relief_m, w.max_grade_deg, w.dem_crs) == (45.0, 8.0, "utm")
    assert (f.n_trips, f.n_vehicles, f.with_obd, f.loose_mount_trips) == (20, 10, False, 1)
    assert f.barometer_fraction == 0.8
