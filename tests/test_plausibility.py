"""app.estimation.plausibility: known answers on synthetic signals, and no false alarm on the
simulator's fleet."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.estimation.plausibility import (
    best_replay_match,
    decode_fingerprint,
    encode_fingerprint,
    flat_fraction,
    kinematic_violations,
    phase_fingerprints,
    replay_similarity,
    signal_fingerprint,
    track_speed_mps,
)
from app.geodesy import EARTH_RADIUS_M
from app.simulation.fleet import SimulatedWorld
from app.trips import parse_trip

M_PER_DEG_LAT = EARTH_RADIUS_M * np.pi / 180.0


def vibrating_accelerometer(
    seconds: float, rate_hz: float = 100.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Gravity plus band-limited shaking whose strength wanders from second to second (a road)."""
    rng = np.random.default_rng(seed)
    t = 1_600_000_000.0 + np.arange(0.0, seconds, 1.0 / rate_hz)
    envelope = np.exp(np.repeat(rng.normal(0.0, 0.5, int(seconds * 4) + 1), int(rate_hz / 4)))
    shake = rng.normal(0.0, 0.3, (t.size, 3)) * envelope[: t.size, None]
    acc = shake + np.array([0.0, 0.0, 9.81]) + rng.normal(0.0, 0.02, (t.size, 3))
    return t, acc


def track(speed_mps: np.ndarray, rate_hz: float = 1.0) -> tuple[np.ndarray, ...]:
    """A straight northbound GNSS track driving `speed_mps[i]` during second i."""
    t = 1_600_000_000.0 + np.arange(speed_mps.size + 1) / rate_hz
    north_m = np.concatenate(([0.0], np.cumsum(speed_mps / rate_hz)))
    lat = 45.0 + north_m / M_PER_DEG_LAT
    lon = np.full(t.size, 7.0)
    return t, lat, lon


# --- flat-lined sensors ----------------------------------------------------------------------


def test_a_constant_stream_is_flat_and_a_noisy_one_is_not() -> None:
    t = np.arange(0.0, 60.0, 0.01)
    constant = np.tile([0.0, 0.0, 9.81], (t.size, 1))
    assert flat_fraction(t, constant) == 1.0
    noisy = constant + np.random.default_rng(1).normal(0.0, 0.01, constant.shape)
    assert flat_fraction(t, noisy) == 0.0


def test_flat_fraction_counts_the_flat_windows() -> None:
    # 60 s at 100 Hz in 12 windows of 5 s; the readings freeze for the last 30 s (6 windows)
    t = np.arange(0.0, 60.0, 0.01)
    values = np.random.default_rng(2).normal(0.0, 0.05, (t.size, 3))
    values[t >= 30.0] = values[np.searchsorted(t, 30.0)]
    assert flat_fraction(t, values) == pytest.approx(6 / 12)
    # one axis that keeps moving is enough for a window not to be flat
    values[t >= 30.0, 1] += np.sin(t[t >= 30.0])
    assert flat_fraction(t, values) == 0.0


def test_flat_fraction_ignores_sparse_windows_and_short_streams() -> None:
    assert flat_fraction(np.array([0.0, 1.0]), np.array([1.0, 1.0])) == 0.0
    # one sample every 10 s: no 5 s window holds 3 samples
    t = np.arange(0.0, 100.0, 10.0)
    assert flat_fraction(t, np.ones(t.size)) == 0.0


# --- kinematics ------------------------------------------------------------------------------


def test_speed_from_positions_recovers_a_known_speed() -> None:
    t, lat, lon = track(np.full(100, 25.0))
    _, v = track_speed_mps(t, lat, lon)
    np.testing.assert_allclose(v, 25.0, rtol=1e-3)


def test_a_normal_drive_breaks_no_limit() -> None:
    # accelerate at 2 m/s^2 to 30 m/s, cruise, brake at 4 m/s^2
    v = np.concatenate((np.arange(0.0, 30.0, 2.0), np.full(120, 30.0), np.arange(30.0, 0.0, -4.0)))
    t, lat, lon = track(v)
    kv = kinematic_violations(t, lat, lon, np.concatenate((v, [0.0])))
    assert (kv.speed_s, kv.accel_s, kv.jerk_s) == (0.0, 0.0, 0.0)
    assert kv.max_speed_mps == pytest.approx(30.0, abs=0.5)


def test_sixty_seconds_at_150_mps_are_sixty_seconds_too_fast() -> None:
    v = np.concatenate((np.full(60, 20.0), np.full(60, 150.0), np.full(60, 20.0)))
    t, lat, lon = track(v)
    kv = kinematic_violations(t, lat, lon, None)
    # the 2 s baselines blur each edge by a second
    assert 58.0 <= kv.speed_s <= 62.0
    assert kv.max_speed_mps == pytest.approx(150.0, rel=0.01)


def test_reported_speed_counts_even_when_positions_agree_with_a_slow_car() -> None:
    t, lat, lon = track(np.full(100, 10.0))
    reported = np.full(t.size, 10.0)
    reported[20:50] = 120.0
    kv = kinematic_violations(t, lat, lon, reported)
    assert kv.speed_s == 30.0
    assert kv.accel_s > 0  # 10 -> 120 m/s within a second


def test_a_speed_that_jumps_every_second_is_impossible_acceleration_and_jerk() -> None:
    # 10 and 40 m/s alternating: 30 m/s^2 either way, each second
    v = np.where(np.arange(120) % 2 == 0, 10.0, 40.0)
    t, lat, lon = track(np.full(120, 25.0))
    kv = kinematic_violations(t, lat, lon, np.concatenate((v, [10.0])))
    assert kv.speed_s == 0.0
    assert kv.accel_s > 100 and kv.jerk_s > 100


def test_one_gnss_glitch_lasts_only_seconds() -> None:
    t, lat, lon = track(np.full(300, 15.0))
    lat = lat.copy()
    lat[150] += 300.0 / M_PER_DEG_LAT  # one fix 300 m off
    kv = kinematic_violations(t, lat, lon, None)
    assert 0 < kv.speed_s <= 4


# --- fingerprints ----------------------------------------------------------------------------


def test_fingerprint_has_the_promised_size_and_codec_round_trips() -> None:
    t, acc = vibrating_accelerometer(300.0)
    fp = signal_fingerprint(t, acc)
    assert fp.dtype == np.int8 and fp.size == 1200  # 300 s at 4 Hz: 1.2 kB
    np.testing.assert_array_equal(decode_fingerprint(encode_fingerprint(fp)), fp)
    assert signal_fingerprint(t[:3], acc[:3]).size == 0


def test_a_replay_matches_its_original_despite_shift_crop_rotation_and_noise() -> None:
    t, acc = vibrating_accelerometer(400.0, seed=3)
    original = signal_fingerprint(t, acc)
    rng = np.random.default_rng(4)
    c, s = np.cos(0.7), np.sin(0.7)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    k = np.searchsorted(t, t[0] + 37.3)  # the copy starts 37.3 s into the original
    copy_t = t[k:] + 86_400.0  # a day later
    copy_acc = acc[k:] @ rot.T + rng.normal(0.0, 0.02, acc[k:].shape)
    match = best_replay_match(original, phase_fingerprints(copy_t, copy_acc))
    assert match.similarity > 0.9
    assert match.lag_s == pytest.approx(37.3, abs=0.3)
    assert match.overlap_s == pytest.approx(400.0 - 37.3, abs=1.0)


def test_two_independent_drives_do_not_match() -> None:
    ta, a = vibrating_accelerometer(400.0, seed=5)
    tb, b = vibrating_accelerometer(400.0, seed=6)
    match = best_replay_match(signal_fingerprint(ta, a), phase_fingerprints(tb, b))
    assert match.similarity < 0.3


def test_replay_similarity_needs_the_minimum_overlap() -> None:
    t, acc = vibrating_accelerometer(100.0, seed=7)
    fp = signal_fingerprint(t, acc)
    assert replay_similarity(fp, fp, min_overlap_s=120.0).similarity == 0.0
    assert replay_similarity(fp, fp, min_overlap_s=60.0).similarity == pytest.approx(1.0)


@settings(max_examples=25, deadline=None)
@given(lag=st.integers(-300, 300), n=st.integers(600, 900), m=st.integers(600, 900))
def test_replay_similarity_finds_the_lag_of_a_cut_out_piece(lag: int, n: int, m: int) -> None:
    rng = np.random.default_rng(n * 1000 + m)
    base = rng.normal(0.0, 1.0, 2000)
    start = 500
    a = base[start : start + n]
    b = base[start + lag : start + lag + m]
    match = replay_similarity(a, b, rate_hz=4.0, min_overlap_s=60.0)
    assert match.similarity == pytest.approx(1.0)
    assert match.lag_s == pytest.approx(lag / 4.0)


# --- no false alarm on the simulator's fleet -------------------------------------------------


def test_the_simulated_fleet_is_plausible_and_its_trips_are_all_different(
    small_world: tuple[SimulatedWorld, object],
) -> None:
    sim, _ = small_world
    trips = [parse_trip(t.doc) for t in sim.trips]
    fps = []
    for trip in trips:
        assert flat_fraction(trip.accelerometer.t_s, trip.accelerometer.xyz) == 0.0
        assert flat_fraction(trip.gyroscope.t_s, trip.gyroscope.xyz) == 0.0
        g = trip.gps
        kv = kinematic_violations(g.t_s, g.lat_deg, g.lon_deg, g.speed_mps)
        assert (kv.speed_s, kv.accel_s, kv.jerk_s) == (0.0, 0.0, 0.0)
        fps.append(phase_fingerprints(trip.accelerometer.t_s, trip.accelerometer.xyz))
    for i in range(len(fps)):
        for j in range(len(fps)):
            if i != j:
                assert best_replay_match(fps[i][0], fps[j]).similarity < 0.4


def test_real_recordings_are_plausible() -> None:
    """Real phones in real cars (Sensor Logger Android, SensorLog iPhone at 10 Hz, comma2k19):
    no detector fires on them."""
    from shared_data import require_shared
    from test_real_drive_comma2k19 import comma_trip

    from app.estimation.plausibility import PlausibilityParams
    from app.importers import import_file
    from app.processing.plausibility import implausible_reason

    docs = [
        import_file(require_shared("sensorlogger-android-pune")).trip,
        import_file(require_shared("sensorlog-iphonex-canbus-austin/dataset1_phone.csv")).trip,
        comma_trip(require_shared("comma2k19-example/40"))[0],
    ]
    for doc in docs:
        trip = parse_trip(doc)
        assert implausible_reason(trip, PlausibilityParams()) is None, trip.trip_id
