"""Trip-only mode on a real drive with a ground-truth pose: comma2k19 (Toyota RAV4, San
Francisco, 60 s). The drive has no stop, so the alignment falls back to the mean specific
force and its anchors keep an offset (the drive's mean pitch, -0.86 deg); with no DEM for San
Francisco at hand, the drive's own GNSS altitude carries the level (`app.estimation.height`).
The test bounds the absolute error against the INS truth (issue 9's targets: AE50 <= 0.25,
AE90 <= 0.5 deg) and the shape (the error less its median); both are printed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyproj
import pytest
from shared_data import require_shared

from app.estimation.pipeline import estimate_trip
from app.trips import parse_trip


def comma_trip(base: Path) -> tuple[dict, np.ndarray, np.ndarray]:
    def load(p: str) -> np.ndarray:
        return np.load(base / p)

    acc_t, acc = (
        load("processed_log/IMU/accelerometer/t"),
        load("processed_log/IMU/accelerometer/value"),
    )
    gyr_t, gyr = load("processed_log/IMU/gyro/t"), load("processed_log/IMU/gyro/value")
    gnss_t, gnss = (
        load("processed_log/GNSS/live_gnss_ublox/t"),
        load("processed_log/GNSS/live_gnss_ublox/value"),
    )
    can_t, can = load("processed_log/CAN/speed/t"), load("processed_log/CAN/speed/value")[:, 0]
    # u-blox rows: lat, lon, speed m/s, UTC ms, altitude m, bearing deg (the course agrees
    # with the track's: 2-3 deg, north-north-east); its UTC stamp maps
    # the logs' boot clock to the UNIX epoch
    to_epoch = float(np.median(gnss[:, 3] / 1000.0 - gnss_t))
    doc = {
        "schema": "roadgrade.trip/v1",
        "trip_id": "comma2k19-example-1-40",
        "device_id": "comma-eon",
        "vehicle_id": "toyota-rav4",
        "streams": {
            # device axes forward/right/down, right-handed, specific force with gravity
            "accelerometer": {
                "t": acc_t + to_epoch,
                "x": acc[:, 0],
                "y": acc[:, 1],
                "z": acc[:, 2],
            },
            "gyroscope": {"t": gyr_t + to_epoch, "x": gyr[:, 0], "y": gyr[:, 1], "z": gyr[:, 2]},
            "gps": {
                "t": gnss_t + to_epoch,
                "lat": gnss[:, 0],
                "lon": gnss[:, 1],
                "speed": gnss[:, 2],
                "bearing": gnss[:, 5],
                "altitude": gnss[:, 4],
            },
            "obd_speed": {"t": can_t + to_epoch, "speed": can},
        },
    }
    # truth: grade from the INS/GNSS pose's ECEF velocity against the local geodetic up
    pos, vel = load("global_pose/frame_positions"), load("global_pose/frame_velocities")
    t_pose = load("global_pose/frame_times") + to_epoch
    lon, lat, _ = pyproj.Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True).transform(
        *pos.T
    )
    la, lo = np.radians(lat), np.radians(lon)
    up = np.column_stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)])
    v_up = (vel * up).sum(axis=1)
    v_h = np.sqrt(np.maximum((vel**2).sum(axis=1) - v_up**2, 1e-9))
    return doc, t_pose, np.degrees(np.arctan2(v_up, v_h))


def test_trip_only_profile_on_the_comma2k19_drive() -> None:
    base = require_shared("comma2k19-example/40")
    doc, t_pose, grade_true = comma_trip(base)
    assert grade_true.min() < -2.0 and grade_true.max() > 3.0  # about -4.5 % .. +6 %
    res = estimate_trip(parse_trip(doc), keep_signals=True)
    assert res.status == "processed", res.reason
    assert res.calibration is not None and res.calibration.method == "fallback-mean"
    assert res.offset_method == "heights" and res.level_sources["gnss"]["share"] > 0.5
    assert res.offset_se_deg is not None and res.offset_se_deg < 0.5
    sig = res.signals
    assert res.track is not None
    truth = np.interp(res.track.time_s + sig.t_s[0], t_pose, grade_true)
    err = res.track.grade_deg - truth
    ok = np.isfinite(err)
    assert ok.mean() > 0.9
    bias = float(np.median(err[ok]))
    ae = np.abs(err[ok])
    shape = np.abs(err[ok] - bias)
    print(
        f"\ncomma2k19 trip-only: AE50 {np.percentile(ae, 50):.3f} "
        f"AE90 {np.percentile(ae, 90):.3f} deg (offset {bias:+.3f} deg); "
        f"shape AE50 {np.percentile(shape, 50):.3f} AE90 {np.percentile(shape, 90):.3f} deg; "
        f"k={res.suspension_k_deg_per_mps2:.2f} deg/(m/s^2)"
    )
    assert np.percentile(shape, 50) < 0.25
    assert np.percentile(shape, 90) < 0.5
    assert np.percentile(ae, 50) <= 0.25
    assert np.percentile(ae, 90) <= 0.5
    assert abs(bias) < 0.25


def test_the_comma2k19_trip_converts_to_a_valid_trip() -> None:
    base = require_shared("comma2k19-example/40")
    doc, _, _ = comma_trip(base)
    trip = parse_trip(doc)
    assert trip.notes == ()
    assert 100 < trip.accelerometer.rate_hz < 110
    assert trip.obd_speed is not None and len(trip.obd_speed) > 4000
    assert np.median(np.linalg.norm(trip.accelerometer.xyz, axis=1)) == pytest.approx(9.8, abs=0.3)
