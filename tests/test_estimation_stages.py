"""Known-answer tests of the per-trip stages on synthetic signals with known truth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from synthetic import PERFECT_PHONE, straight_path, synthetic_doc

from app.estimation import preprocess
from app.estimation.alignment import AlignmentError, align, find_stationary
from app.estimation.drift import correct_profile
from app.estimation.offset import elevation_offset, similarity
from app.estimation.params import AlignmentParams, DriftParams, EstimationParams, OffsetParams
from app.estimation.pipeline import estimate_trip
from app.estimation.preprocess import block_means, lowpass, speed_on_timeline
from app.trips import parse_trip


def track_error(result, truth: dict, lo_m: float, hi_m: float) -> np.ndarray:
    """Track-profile error against the truth on [lo_m, hi_m] of true distance."""
    sig = result.signals
    tb = sig.extras["track"]
    t = tb.time_s + sig.t_s[0]
    s_true = np.interp(t, truth["t_s"], truth["s_m"])
    g_true = np.interp(t, truth["t_s"], truth["road_grade_deg"])
    sel = (s_true > lo_m) & (s_true < hi_m) & np.isfinite(tb.grade_deg)
    return (tb.grade_deg - g_true)[sel]


def test_lowpass_is_zero_phase() -> None:
    rate = 200.0
    t = np.arange(0, 20, 1 / rate)
    x = np.sin(2 * np.pi * 0.5 * t)
    y = lowpass(x, 4.0, rate)
    # a 0.5 Hz sine under a 4 Hz cut-off passes unchanged and unshifted
    assert np.max(np.abs(y[400:-400] - x[400:-400])) < 2e-3


@pytest.mark.parametrize("factor", [1, 2, 5, 10])
def test_block_means_are_the_reshaped_means(factor: int) -> None:
    x = np.random.default_rng(factor).normal(size=(1003, 3)) + 9.8
    n = x.shape[0] // factor * factor
    ref = x[:n].reshape(n // factor, factor, 3).mean(axis=1)
    out = block_means(x, factor)
    if factor < 8:  # numpy's pairwise summation starts at 8
        assert np.array_equal(out, ref)
    np.testing.assert_allclose(out, ref, rtol=1e-15)
    np.testing.assert_allclose(block_means(x[:, 0], factor), ref[:, 0], rtol=1e-15)


def test_xcorr_lag_lag_by_lag_is_the_fft_correlation(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(3)
    a = np.convolve(rng.normal(size=5000), np.ones(20) / 20, mode="same")
    b = np.roll(a, 17) + 0.1 * rng.normal(size=a.size)
    direct = preprocess._xcorr_lag(a, b, 40)
    monkeypatch.setattr(preprocess, "_DIRECT_MAX_LAGS", 0)
    fft = preprocess._xcorr_lag(a, b, 40)
    assert direct[0] == fft[0] == 17
    assert abs(direct[1] - fft[1]) < 1e-12


def test_speed_on_timeline_interpolates_and_smooths() -> None:
    t_src = np.arange(0, 60, 0.1)
    v_src = np.round((5 + 2 * np.sin(t_src / 5)) * 3.6) / 3.6  # integer km/h
    t = np.arange(1, 59, 0.005)
    v = speed_on_timeline(t_src, v_src, t, 0.7, 200.0)
    assert np.max(np.abs(v - (5 + 2 * np.sin(t / 5)))) < 0.15


@pytest.mark.parametrize("grade_deg", [-4.0, 0.0, 3.0])
def test_constant_grade_road_gives_that_grade(grade_deg: float) -> None:
    doc, truth = synthetic_doc(straight_path(grade_deg), seed=1)
    res = estimate_trip(parse_trip(doc), keep_signals=True)
    assert res.status == "processed", res.reason
    err = track_error(res, truth, 120.0, 1500.0)
    assert err.size > 1000
    # OBD-II speed in whole km/h limits the accelerometer's anchors to a few tenths of a degree
    assert abs(np.median(err)) < 0.1, np.median(err)
    assert np.percentile(np.abs(err), 90) < 0.35


def test_known_mount_rotation_is_recovered() -> None:
    mount = Rotation.from_euler("zyx", [123.0, -35.0, 71.0], degrees=True)
    doc, _ = synthetic_doc(straight_path(1.0), mount=mount, seed=2)
    trip = parse_trip(doc)
    res = estimate_trip(trip, keep_signals=True)
    rot = np.asarray(res.calibration.rotation)  # rows: x_u, y_u, z_u in phone axes
    truth = mount.as_matrix()  # body_from_phone: rows are the body axes in phone axes
    angle = Rotation.from_matrix(rot @ truth.T).magnitude()
    assert np.degrees(angle) < 0.5


def test_alignment_without_straight_acceleration_is_a_clear_rejection() -> None:
    n = 200 * 120
    t = np.arange(n) / 200.0
    acc = np.tile([0.0, 0.0, 9.80665], (n, 1))
    gyro = np.zeros((n, 3))
    v = np.full(n, 10.0)
    with pytest.raises(AlignmentError, match="forward axis"):
        align(t, acc, gyro, v, np.zeros(n), 200.0, AlignmentParams())


def test_stationary_periods_are_found() -> None:
    rate = 200.0
    n = int(60 * rate)
    rng = np.random.default_rng(0)
    acc = np.tile([0.0, 0.0, 9.81], (n, 1)) + rng.normal(0, 0.005, (n, 3))
    moving = slice(int(20 * rate), int(40 * rate))
    acc[moving] += rng.normal(0, 0.4, (int(20 * rate), 3))
    gyro = rng.normal(0, 0.001, (n, 3))
    gyro[moving] += rng.normal(0, 0.05, (int(20 * rate), 3))
    stops = find_stationary(acc, gyro, None, rate, AlignmentParams())
    assert len(stops) == 2
    assert stops[0][1] / rate == pytest.approx(20.0, abs=1.0)
    assert stops[1][0] / rate == pytest.approx(40.0, abs=1.0)


def test_known_linear_drift_is_removed() -> None:
    x = (np.arange(5000) + 0.5) * 0.2
    truth = 2.0 * np.sin(x / 80.0)
    gyro = truth + 0.7 + 0.004 * x  # level offset and linear drift
    xa = (np.arange(500) + 0.5) * 2.0
    rng = np.random.default_rng(3)
    anchors = 2.0 * np.sin(xa / 80.0) + rng.normal(0, 0.2, xa.size)
    anchors[rng.uniform(size=xa.size) < 0.6] = np.nan  # sparse, as in stable driving
    g2 = gyro.reshape(500, 10).mean(axis=1)
    out = correct_profile(gyro, x, anchors, xa, g2, 1000.0, DriftParams())
    assert out is not None
    assert np.max(np.abs(out - truth)) < 0.12


def test_drift_without_anchors_gives_nothing_and_one_anchor_a_level_shift() -> None:
    x = (np.arange(100) + 0.5) * 0.2
    xa = (np.arange(10) + 0.5) * 2.0
    g2 = np.zeros(10)
    assert (
        correct_profile(np.zeros(100), x, np.full(10, np.nan), xa, g2, 20.0, DriftParams()) is None
    )
    a = np.full(10, np.nan)
    a[4] = 1.5
    out = correct_profile(np.zeros(100), x, a, xa, g2, 20.0, DriftParams())
    assert out is not None and np.allclose(out, 1.5)


def test_similarity_known_answer() -> None:
    p = np.zeros(200)
    rng = np.random.default_rng(0)
    q = rng.normal(0, 1.0, 200) + 5.0  # var(P - Q) = 1 deg^2 -> s = 1/2
    s = similarity(p, q, 2.0, 100.0)
    assert np.nanmedian(s) == pytest.approx(0.5, abs=0.12)
    assert np.nanmedian(similarity(p, p + 3.0, 2.0, 100.0)) == pytest.approx(1.0)  # offset-blind


def test_elevation_offset_recovers_a_known_offset_despite_a_bridge() -> None:
    step = 2.0
    x = np.arange(0.0, 6000.0, step)
    true_grade = 2.0 * np.sin(x / 400.0)
    z = np.cumsum(np.sin(np.radians(true_grade))) * step
    rng = np.random.default_rng(5)
    dem = z + np.convolve(rng.normal(0, 2.0, x.size), np.ones(50) / np.sqrt(50), mode="same")
    bridge = (x > 2000) & (x < 2400)
    dem[bridge] -= 14.0 * np.sin(np.pi * (x[bridge] - 2000) / 400)  # the DEM sees the valley
    offset = 1.7
    est = elevation_offset(x, true_grade + offset, dem, np.ones_like(x), step, OffsetParams())
    assert est is not None
    assert est.offset_deg == pytest.approx(offset, abs=0.05)


def test_dive_and_squat_gradients_are_estimated() -> None:
    doc, _ = synthetic_doc(straight_path(0.5, stops_m=(300.0, 600.0, 900.0, 1200.0)), seed=4)
    res = estimate_trip(parse_trip(doc))
    # VEHICLES[0]: 0.42 deg per m/s^2 braking, squat 70 % of that (the holder adds nothing)
    assert res.suspension_k_deg_per_mps2 == pytest.approx(0.42, abs=0.08)
    assert res.suspension_k_squat_deg_per_mps2 == pytest.approx(0.42 * 0.70, abs=0.08)


def test_noisy_phone_still_close_on_constant_grade() -> None:
    from app.simulation.scenarios import PHONES

    doc, truth = synthetic_doc(straight_path(2.0), seed=6, phone=PHONES["mpu6500-class"])
    res = estimate_trip(parse_trip(doc), keep_signals=True)
    err = track_error(res, truth, 120.0, 1500.0)
    # no DEM, so the calibration's accelerometer-bias offset stays: bound it loosely and the
    # shape (error about its median) tightly
    assert abs(np.median(err)) < 1.0
    assert np.percentile(np.abs(err - np.median(err)), 90) < 0.45


def test_trip_that_never_moves_is_rejected() -> None:
    doc, _ = synthetic_doc(straight_path(0.0), seed=1)
    for k in "xyz":
        doc["streams"]["gyroscope"][k] = doc["streams"]["gyroscope"][k] * 0.0
    doc["streams"]["obd_speed"]["speed"] = doc["streams"]["obd_speed"]["speed"] * 0.0
    doc["streams"]["gps"]["speed"] = doc["streams"]["gps"]["speed"] * 0.0
    res = estimate_trip(parse_trip(doc), params=EstimationParams())
    assert res.status == "rejected"
    assert "never moves" in (res.reason or "")


def test_perfect_phone_is_really_perfect() -> None:
    assert PERFECT_PHONE.gyro_turn_on_bias_dps == 0.0


def test_the_fused_acceleration_sees_stops_and_starts_that_gnss_speed_smears() -> None:
    """No OBD-II: the speed's derivative from 1 Hz GNSS speed is smoothed over seconds; the
    accelerometer's forward force less gravity along the gyro pitch is not (pitch.py)."""
    doc, truth = synthetic_doc(
        straight_path(3.0, stops_m=(400.0, 800.0, 1200.0)), seed=8, with_obd=False
    )
    fused = estimate_trip(parse_trip(doc), keep_signals=True)
    plain = estimate_trip(
        parse_trip(doc),
        params=EstimationParams().with_overrides({"pitch.accel_fusion_cutoff_hz": 0.0}),
        keep_signals=True,
    )
    errs = []
    for res in (fused, plain):
        sig = res.signals
        a_true = np.interp(sig.t_s, truth["t_s"], truth["accel_mps2"])
        busy = (sig.speed_mps > 1.0) & (np.abs(a_true) > 0.5)
        assert busy.sum() > 1000
        errs.append(float(np.percentile(np.abs(sig.accel_mps2 - a_true)[busy], 90)))
    assert errs[0] < 0.1
    assert errs[0] < 0.5 * errs[1]
