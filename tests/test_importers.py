"""Importers on real logger exports (../shared/data): units, sign conventions, clocks, errors.

The checks are physical wherever the data allow: gravity's magnitude and direction, the
gyroscope's handedness against the GNSS course or against the gravity vector's rotation, the
magnetic field's dip, vehicle speed against GPS speed, and positions in the right country.
Every document that can make a trip is fed through `app.trips.parse_trip`, the contract's
validator, after a JSON round trip.
"""

from __future__ import annotations

import csv
import io
import os
import random
import zipfile
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pytest
from pushdata import push_batches
from test_importers_hostile import RELATIVE_ALTITUDE_ONLY, without_barometer

from app.importers import (
    LoggerFormatError,
    assemble_sensorlogger_push,
    detect_format,
    import_can_speed_csv,
    import_file,
    import_sensorlog,
    import_sensorlogger,
    import_torque,
    merge_obd_speed,
    obd_speed_from_torque,
)
from app.trips import TripError, parse_trip, trip_to_bytes
from app.trips.model import GRAVITY_MPS2, Trip


def _shared_data() -> Path:
    from shared_data import shared_data_dir

    found = shared_data_dir()
    return found if found is not None else Path(__file__).resolve().parents[2] / "shared" / "data"


DATA = _shared_data()
if not DATA.is_dir() and os.environ.get("CI", "").lower() in ("1", "true", "yes"):
    raise RuntimeError(f"real logger exports not found at {DATA} (CI must have ../shared/data)")
pytestmark = pytest.mark.skipif(
    not DATA.is_dir(),
    reason=f"real logger exports not found at {DATA} (set ROADGRADE_SHARED_DATA to their folder)",
)

PUNE = DATA / "sensorlogger-android-pune"
IOS_ZIP = DATA / "sensorlogger-ios-waterways" / "SensorLogger-2025-04-28_22-04-35.zip"
JSON_EXPORT = DATA / "sensorlogger-json-export-ios" / "2022-06-14_03-15-05.json"
S24 = DATA / "sensorlogger-android-s24-highway-location"
AUSTIN_PHONE = DATA / "sensorlog-iphonex-canbus-austin" / "dataset1_phone.csv"
AUSTIN_CAR = DATA / "sensorlog-iphonex-canbus-austin" / "dataset1_car.csv"
SENSORLOG_ZIP = (
    DATA / "sensorlog-ios-waterways" / "SensorLogFiles_my_iOS_device_250311_14-55-58.zip"
)
TORQUE = DATA / "torque-pro-tracklog-malaysia" / "trackLog.csv"
# the iOS zip's sensors that a trip uses, as files and as push names (lower case)
EXPORT_SENSORS = ("Accelerometer", "Gravity", "Gyroscope", "Magnetometer", "Location", "Barometer")


# ----------------------------------------------------------------------------- helpers


def validated(doc: dict[str, Any]) -> Trip:
    """The contract's validator on the document as it would be uploaded (JSON bytes)."""
    return parse_trip(orjson.loads(trip_to_bytes(doc)))


def xyz(stream: dict[str, np.ndarray]) -> np.ndarray:
    return np.column_stack([stream[k] for k in ("x", "y", "z")])


def utc(t_s: float) -> datetime:
    return datetime.fromtimestamp(t_s, UTC)


def interp_rows(t_new: np.ndarray, t: np.ndarray, v: np.ndarray) -> np.ndarray:
    t0 = t[0]
    return np.column_stack([np.interp(t_new - t0, t - t0, v[:, k]) for k in range(v.shape[1])])


def heading_check(trip: Trip, window_s: float, min_speed_mps: float) -> tuple[float, float]:
    """Correlation and gain of gyro heading change against minus the GNSS course change.

    The rate about the up axis (the accelerometer's direction, smoothed over two seconds,
    since the contract's accelerometer points up at rest) integrates to the heading change,
    counter-clockwise positive; the GNSS course is clockwise from north, hence the minus. A
    left-handed gyroscope or a wrongly signed accelerometer turns the correlation negative.
    """
    acc, gyro, gps = trip.accelerometer, trip.gyroscope, trip.gps
    kernel = max(1, round(2.0 * acc.rate_hz))
    smooth = np.column_stack(
        [np.convolve(acc.xyz[:, k], np.ones(kernel) / kernel, mode="same") for k in range(3)]
    )
    up = interp_rows(gyro.t_s, acc.t_s, smooth)
    up /= np.linalg.norm(up, axis=1)[:, None]
    yaw_rate = (gyro.xyz * up).sum(axis=1)
    dt = np.diff(gyro.t_s)
    heading = np.concatenate(([0.0], np.cumsum(0.5 * (yaw_rate[1:] + yaw_rate[:-1]) * dt)))
    # the logger's Doppler course; positions 1 s apart are too noisy at town speeds
    course = np.deg2rad(gps.bearing_deg)
    speed = np.nan_to_num(gps.speed_mps)
    gyro_turns, gnss_turns = [], []
    t = gps.t_s[0]
    while t + window_s <= gps.t_s[-1]:
        i, j = (int(k) for k in np.searchsorted(gps.t_s, [t, t + window_s]))
        j = min(j, gps.t_s.size - 1)
        t += window_s
        if j <= i or not (np.isfinite(course[i]) and np.isfinite(course[j])):
            continue
        if speed[i : j + 1].min() <= min_speed_mps:
            continue
        a, b = (int(k) for k in np.searchsorted(gyro.t_s, [gps.t_s[i], gps.t_s[j]]))
        if b - a < 2 or np.diff(gyro.t_s[max(a - 1, 0) : b + 1]).max() > 1.0:
            continue  # a gap in the gyroscope stream (the Pune export has one of 85 s)
        h0, h1 = np.interp([gps.t_s[i], gps.t_s[j]], gyro.t_s, heading)
        gyro_turns.append(h1 - h0)
        gnss_turns.append(-np.angle(np.exp(1j * (course[j] - course[i]))))
    a, b = np.array(gyro_turns), np.array(gnss_turns)
    assert a.size >= 10, "too few windows with a moving vehicle"
    return float(np.corrcoef(a, b)[0, 1]), float(np.polyfit(b, a, 1)[0])


def read_zip_csv(zip_path: Path, base: str) -> dict[str, list[str]]:
    """A CSV inside a zip as columns, read independently of the importer."""
    with zipfile.ZipFile(zip_path) as zf:
        name = next(n for n in zf.namelist() if n.endswith("/" + base) or n == base)
        rows = list(csv.reader(io.TextIOWrapper(zf.open(name), "utf-8")))
    return {h: [r[i] for r in rows[1:]] for i, h in enumerate(rows[0])}


def read_csv_file(path: Path) -> dict[str, list[str]]:
    with path.open(encoding="utf-8", newline="") as fh:
        rows = list(csv.reader(fh))
    return {h: [r[i] for r in rows[1:]] for i, h in enumerate(rows[0])}


def dip_deg(field: np.ndarray, down: np.ndarray) -> float:
    """Median angle of the magnetic field below the horizontal plane, in degrees."""
    cos = (field * down).sum(1) / (np.linalg.norm(field, axis=1) * np.linalg.norm(down, axis=1))
    return float(np.rad2deg(np.arcsin(np.median(cos))))


def within(values: np.ndarray, lo: float, hi: float) -> bool:
    """All values strictly between lo and hi."""
    return bool(lo < np.min(values) and np.max(values) < hi)


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))


def seconds_from_ns_text(cells: list[str]) -> np.ndarray:
    return np.array([int(c) // 10**9 + (int(c) % 10**9) / 1e9 for c in cells])


# --------------------------------------------------------------- Sensor Logger, Android


@pytest.fixture(scope="module")
def pune() -> Any:
    return import_sensorlogger(PUNE)


def test_android_folder_is_read_as_android_with_total_acceleration(pune: Any) -> None:
    assert pune.source_format == "sensorlogger-csv-dir"
    assert detect_format(PUNE) == "sensorlogger-csv-dir"
    trip = validated(pune.trip)
    # TotalAcceleration.csv (with gravity) is the accelerometer, all 23,339 rows of it
    total = read_csv_file(PUNE / "TotalAcceleration.csv")
    assert len(trip.accelerometer) == len(total["time"]) == 23339
    np.testing.assert_allclose(trip.accelerometer.xyz[:5, 2], [float(v) for v in total["z"][:5]])
    assert any("TotalAcceleration is Android-only" in n for n in pune.notes)


def test_android_times_are_exact_epoch_seconds_from_nanoseconds(pune: Any) -> None:
    raw = read_csv_file(PUNE / "Gyroscope.csv")["time"]
    t = pune.trip["streams"]["gyroscope"]["t"]
    np.testing.assert_allclose(t, seconds_from_ns_text(raw), rtol=0, atol=1e-6)
    assert (np.diff(t) > 0).all()
    assert utc(t[0]).date().isoformat() == "2025-07-10"
    assert 260 < t[-1] - t[0] < 270


def test_android_gravity_magnitude_and_direction(pune: Any) -> None:
    trip = validated(pune.trip)
    mag = np.linalg.norm(trip.accelerometer.xyz, axis=1)
    assert abs(np.median(mag) - GRAVITY_MPS2) < 0.02 * GRAVITY_MPS2
    # the phone lay roughly face up: Android reads +z against gravity
    assert trip.accelerometer.xyz[:, 2].mean() > 0.8 * GRAVITY_MPS2


def test_android_gps_is_in_pune_with_speeds_in_mps(pune: Any) -> None:
    gps = validated(pune.trip).gps
    assert within(gps.lat_deg, 18.44, 18.46)
    assert within(gps.lon_deg, 73.90, 73.92)
    assert 8.0 < np.nanmax(gps.speed_mps) < 15.0
    # the distance covered matches the integrated speed (a km/h mix-up would be 3.6x off)
    lat0 = np.deg2rad(gps.lat_deg.mean())
    step = np.hypot(
        np.diff(gps.lat_deg) * 111_195.0, np.diff(gps.lon_deg) * 111_195.0 * np.cos(lat0)
    )
    speed = np.nan_to_num(gps.speed_mps)
    ride = np.sum(0.5 * (speed[1:] + speed[:-1]) * np.diff(gps.t_s))
    assert 0.7 < ride / step.sum() < 1.3
    # Android 1.28's verticalAccuracy (m) is the altitude's accuracy
    raw = read_csv_file(PUNE / "Location.csv")
    assert len(gps) == len(raw["time"])
    np.testing.assert_allclose(gps.vertical_accuracy_m, np.array(raw["verticalAccuracy"], float))


def test_android_gyroscope_turns_with_the_gnss_course(pune: Any) -> None:
    corr, gain = heading_check(validated(pune.trip), window_s=10.0, min_speed_mps=3.0)
    assert corr > 0.9
    assert 0.8 < gain < 1.2


def test_android_gyroscope_pause_is_reported(pune: Any) -> None:
    # the Pune export's gyroscope stops for 85 s while TotalAcceleration runs on
    assert any(n.startswith("Gyroscope: 1 gap") and "85.5 s" in n for n in pune.notes)
    assert not any(n.startswith("TotalAcceleration") and "gap" in n for n in pune.notes)


def test_android_magnetic_field_dips_like_the_geomagnetic_field_at_pune(pune: Any) -> None:
    # WMM inclination at Pune is about +25 deg (the field points below the horizon)
    trip = validated(pune.trip)
    assert trip.magnetometer is not None
    down = -interp_rows(trip.magnetometer.t_s, trip.accelerometer.t_s, trip.accelerometer.xyz)
    field = trip.magnetometer.xyz
    assert abs(dip_deg(field, down) - 25.0) < 10.0
    assert 25.0 < np.median(np.linalg.norm(field, axis=1)) < 60.0


def test_android_without_metadata_gets_a_content_device_id_and_stable_trip_id(pune: Any) -> None:
    assert pune.trip["device_id"].startswith("anon-")
    again = import_sensorlogger(PUNE)
    assert again.trip["trip_id"] == pune.trip["trip_id"]
    assert import_sensorlogger(PUNE, trip_id="t-1", device_id="d-1").trip["device_id"] == "d-1"


def test_location_only_export_names_the_missing_sensors() -> None:
    with pytest.raises(LoggerFormatError) as err:
        import_sensorlogger(S24)
    msg = str(err.value)
    assert msg.startswith("no accelerometer and gyroscope:")
    assert "Accelerometer.csv" in msg and "Gyroscope.csv" in msg
    assert "GPS" not in msg.split(":")[0]
    with pytest.raises(LoggerFormatError, match="no accelerometer and gyroscope"):
        import_file(S24)


def synthetic_imu_csv(t_ns: np.ndarray, values: tuple[float, float, float]) -> str:
    """A Sensor Logger motion CSV (its column order: time,seconds_elapsed,z,y,x)."""
    x, y, z = values
    lines = ["time,seconds_elapsed,z,y,x"]
    lines += [f"{t},{(t - t_ns[0]) / 1e9:.6f},{z},{y},{x}" for t in t_ns.tolist()]
    return "\n".join(lines) + "\n"


def test_repeated_android_fixes_are_dropped_on_the_real_highway_track() -> None:
    """The S24 track delivers 2,950 of its 6,854 fixes twice within milliseconds."""
    location = (S24 / "Location.csv").read_text(encoding="utf-8")
    t_fix = np.array([int(r.split(",", 1)[0]) for r in location.splitlines()[1:]], dtype=np.int64)
    t_imu = np.arange(t_fix[0], t_fix[-1], 100_000_000, dtype=np.int64)  # 10 Hz
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("rec/Location.csv", location)
        zf.writestr("rec/Metadata.csv", (S24 / "Metadata.csv").read_text(encoding="utf-8"))
        zf.writestr("rec/TotalAcceleration.csv", synthetic_imu_csv(t_imu, (0.1, 0.2, 9.8)))
        zf.writestr("rec/Gyroscope.csv", synthetic_imu_csv(t_imu, (0.0, 0.0, 0.01)))
    result = import_sensorlogger(buf.getvalue())
    gps = validated(result.trip).gps
    assert len(gps) == 6854 - 2950
    assert "Location: dropped 2950 fixes repeating the previous fix's values" in result.notes
    # a highway drive near Charlotte NC: 25-29 m/s typical, fixes in the Carolinas
    assert 24.0 < np.nanmedian(gps.speed_mps) < 32.0
    assert within(gps.lat_deg, 35.1, 35.6)
    assert within(gps.lon_deg, -81.5, -80.5)
    assert result.trip["device_id"] == "37c29426-27fd-4ad3-a356-42ce4313d67e"
    assert result.trip["phone_model"] == "SM-S926U1"
    # verticalAccuracy is 0 (Android: none reported) in every row: no vertical accuracy at all
    assert "vertical_accuracy" not in result.trip["streams"]["gps"]
    assert np.isnan(gps.vertical_accuracy_m).all()


# ------------------------------------------------------------------- Sensor Logger, iOS


@pytest.fixture(scope="module")
def ios() -> Any:
    return import_sensorlogger(IOS_ZIP)


def test_ios_zip_is_accelerometer_plus_gravity_with_the_sign_flipped(ios: Any) -> None:
    assert ios.source_format == "sensorlogger-zip"
    trip = validated(ios.trip)
    user = read_zip_csv(IOS_ZIP, "Accelerometer.csv")
    gravity = read_zip_csv(IOS_ZIP, "Gravity.csv")
    ios_total = np.column_stack(
        [np.array(user[k], float) + np.array(gravity[k], float) for k in ("x", "y", "z")]
    )
    t_user = seconds_from_ns_text(user["time"])
    keep = np.isin(t_user, trip.accelerometer.t_s)
    np.testing.assert_allclose(trip.accelerometer.xyz, -ios_total[keep], atol=1e-9)
    assert "accelerometer: iOS sign convention negated to Android's (+z up lying flat)" in ios.notes


def test_ios_gravity_points_the_android_way_with_the_right_magnitude(ios: Any) -> None:
    """The phone is carried around (user acceleration ~6 m/s^2 rms, 180 pedometer steps), so
    gravity is the long-run mean of the accelerometer, and the phone rests face up for the first
    fraction of a second."""
    trip = validated(ios.trip)
    acc = trip.accelerometer
    gravity = read_zip_csv(IOS_ZIP, "Gravity.csv")
    ios_gravity = np.column_stack([np.array(gravity[k], float) for k in ("x", "y", "z")])
    mean_acc = acc.xyz.mean(axis=0)
    assert abs(np.linalg.norm(mean_acc) - GRAVITY_MPS2) < 0.02 * GRAVITY_MPS2
    # Android convention: the accelerometer reads the reaction to gravity, opposite to iOS's
    # gravity vector
    assert cosine(mean_acc, ios_gravity.mean(axis=0)) < -0.99
    start = acc.xyz[acc.t_s < acc.t_s[0] + 0.3]
    assert start[:, 2].mean() > 7.0  # face up: +z in the Android convention
    assert abs(np.linalg.norm(start.mean(axis=0)) - GRAVITY_MPS2) < 0.03 * GRAVITY_MPS2


def test_ios_gyroscope_is_right_handed_like_android(ios: Any) -> None:
    """In body axes a fixed vector turns as dg/dt = -omega x g; a left-handed (or sign-flipped)
    gyroscope would anti-correlate."""
    trip = validated(ios.trip)
    gravity = read_zip_csv(IOS_ZIP, "Gravity.csv")
    t_g = seconds_from_ns_text(gravity["time"])
    g = np.column_stack([np.array(gravity[k], float) for k in ("x", "y", "z")])
    g_at = interp_rows(trip.gyroscope.t_s, t_g, g)
    rate = np.gradient(g_at, trip.gyroscope.t_s - trip.gyroscope.t_s[0], axis=0)
    predicted = -np.cross(trip.gyroscope.xyz, g_at)
    for k in range(3):
        assert np.corrcoef(rate[:, k], predicted[:, k])[0, 1] > 0.99
    gain = float((rate * predicted).sum() / (predicted * predicted).sum())
    assert 0.95 < gain < 1.05


def test_ios_magnetic_field_dips_below_the_horizon(ios: Any) -> None:
    trip = validated(ios.trip)
    assert trip.magnetometer is not None
    down = -interp_rows(trip.magnetometer.t_s, trip.accelerometer.t_s, trip.accelerometer.xyz)
    # Baltimore: inclination +66 deg outdoors; indoors the field is disturbed but still dips
    assert 30.0 < dip_deg(trip.magnetometer.xyz, down) < 75.0


def test_ios_location_drops_the_stale_fix_and_invalid_speeds(ios: Any) -> None:
    location = read_zip_csv(IOS_ZIP, "Location.csv")
    n_stale = sum(float(v) < 0 for v in location["seconds_elapsed"])
    assert n_stale == 1
    assert (
        "Location: dropped 1 samples with negative seconds_elapsed (buffered before the "
        "recording started, up to 1 s)"
    ) in ios.notes
    gps = validated(ios.trip).gps
    assert len(gps) == len(location["time"]) - n_stale
    assert np.isnan(gps.speed_mps).all()  # speed -1 (invalid) while standing
    assert "speed" not in ios.trip["streams"]["gps"]
    assert within(gps.lat_deg, 39.29, 39.30)
    assert within(gps.lon_deg, -76.60, -76.58)
    # altitudeAboveMeanSeaLevel (46 m) preferred to the ellipsoidal altitude (13 m)
    assert 40.0 < np.nanmedian(gps.altitude_m) < 55.0
    # Metadata's "recording epoch time" (ms) is when recording started, on the same clock
    meta = read_zip_csv(IOS_ZIP, "Metadata.csv")
    start_s = int(meta["recording epoch time"][0]) / 1000.0
    assert utc(start_s).isoformat().startswith("2025-04-28T22:04:35")
    assert 0 <= ios.trip["streams"]["accelerometer"]["t"][0] - start_s < 1.0
    assert 0 < gps.t_s[0] - start_s < 5.0


def test_ios_barometer_is_read_in_hpa_at_1_hz_on_the_trip_clock(ios: Any) -> None:
    raw = read_zip_csv(IOS_ZIP, "Barometer.csv")
    assert list(raw) == ["time", "seconds_elapsed", "relativeAltitude", "pressure"]
    fresh = [i for i, e in enumerate(raw["seconds_elapsed"]) if float(e) >= 0]
    assert len(fresh) == len(raw["time"]) - 1 == 84
    assert (
        "Barometer: dropped 1 samples with negative seconds_elapsed (buffered before the "
        "recording started, up to 1 s)"
    ) in ios.notes
    baro = validated(ios.trip).barometer
    assert baro is not None and len(baro) == 84
    # the values as written (hPa), at the time stamps as written
    np.testing.assert_array_equal(baro.pressure_hpa, [float(raw["pressure"][i]) for i in fresh])
    t_raw = seconds_from_ns_text([raw["time"][i] for i in fresh])
    np.testing.assert_allclose(baro.t_s, t_raw, rtol=0, atol=1e-6)
    # indoors in Baltimore, near sea level, on a calm evening: ~1019.5 hPa, steady to 0.05 hPa
    assert within(baro.pressure_hpa, 1019.4, 1019.7)
    assert np.ptp(baro.pressure_hpa) < 0.05
    assert 0.9 < baro.rate_hz < 1.0  # iOS CMAltimeter: one sample every ~1.03-1.06 s
    # the same clock as the IMU: inside its 91 s span
    acc_t = ios.trip["streams"]["accelerometer"]["t"]
    assert acc_t[0] < baro.t_s[0] < acc_t[0] + 2.0
    assert acc_t[-1] - 5.0 < baro.t_s[-1] < acc_t[-1]


def test_ios_location_vertical_accuracy_becomes_gps_vertical_accuracy(ios: Any) -> None:
    location = read_zip_csv(IOS_ZIP, "Location.csv")
    gps = validated(ios.trip).gps
    kept = [
        float(v)
        for v, e in zip(location["verticalAccuracy"], location["seconds_elapsed"], strict=True)
        if float(e) >= 0
    ]
    np.testing.assert_allclose(gps.vertical_accuracy_m, kept)
    assert within(gps.vertical_accuracy_m, 2.9, 3.3)


def test_ios_metadata_gives_model_and_a_name_hash_device_id(ios: Any) -> None:
    assert ios.trip["phone_model"] == "iPhone 13"
    assert ios.trip["device_id"].startswith("name-")
    assert "iPhone 13" not in ios.trip["device_id"]
    assert any("other phones of the same name share it" in n for n in ios.notes)


def test_ios_zip_bytes_folder_and_path_give_the_same_trip(ios: Any, tmp_path: Path) -> None:
    from_bytes = import_sensorlogger(IOS_ZIP.read_bytes())
    with zipfile.ZipFile(IOS_ZIP) as zf:
        zf.extractall(tmp_path)  # a user who unzipped the export (the test's own files)
    from_folder = import_sensorlogger(tmp_path)
    assert from_bytes.trip["trip_id"] == ios.trip["trip_id"]
    assert from_folder.source_format == "sensorlogger-csv-dir"
    # one recording, one trip: the same id whether uploaded zipped or as extracted files
    assert from_folder.trip["trip_id"] == ios.trip["trip_id"]
    for name, stream in ios.trip["streams"].items():
        for key, values in stream.items():
            np.testing.assert_array_equal(from_folder.trip["streams"][name][key], values)


def test_ios_uncalibrated_accelerometer_in_g_is_a_fallback(ios: Any) -> None:
    """Without Accelerometer.csv and Gravity.csv, AccelerometerUncalibrated (g, iOS sign) is
    used; it agrees with the calibrated sum to a fraction of a m/s^2."""
    buf = io.BytesIO()
    with zipfile.ZipFile(IOS_ZIP) as src, zipfile.ZipFile(buf, "w") as dst:
        for info in src.infolist():
            if not info.filename.endswith(("/Accelerometer.csv", "/Gravity.csv")):
                dst.writestr(info, src.read(info))
    result = import_sensorlogger(buf.getvalue())
    assert "accelerometer: AccelerometerUncalibrated in g converted to m/s^2" in result.notes
    raw = validated(result.trip).accelerometer
    cal = validated(ios.trip).accelerometer
    diff = interp_rows(cal.t_s, raw.t_s, raw.xyz) - cal.xyz
    assert np.median(np.abs(diff)) < 0.5


# ------------------------------------------------------------- Sensor Logger JSON export


def test_json_export_reads_strings_and_drops_the_stale_zero_samples() -> None:
    result = import_sensorlogger(JSON_EXPORT)
    assert result.source_format == "sensorlogger-json"
    assert detect_format(JSON_EXPORT) == "sensorlogger-json"
    records = orjson.loads(JSON_EXPORT.read_bytes())
    assert all(isinstance(v, str) for r in records for v in r.values())
    for sensor in ("Accelerometer", "Gravity", "Gyroscope", "Magnetometer"):
        assert (
            f"{sensor}: dropped 1 samples with negative seconds_elapsed (buffered before the "
            "recording started, up to 328883 s)"
        ) in result.notes
    streams = result.trip["streams"]
    acc = xyz(streams["accelerometer"])
    assert len(acc) == 79
    assert np.linalg.norm(acc, axis=1).min() > 3.0  # the all-zero stale sample is gone
    assert utc(streams["accelerometer"]["t"][0]).isoformat().startswith("2022-06-14T03:15")

    def fresh(sensor: str) -> np.ndarray:
        rows = [r for r in records if r["sensor"] == sensor and float(r["seconds_elapsed"]) > 0]
        return np.array([[float(r[k]) for k in ("x", "y", "z")] for r in rows])

    gravity, user = fresh("Gravity"), fresh("Accelerometer")
    np.testing.assert_allclose(np.linalg.norm(gravity, axis=1), GRAVITY_MPS2, rtol=1e-3)
    # iOS: with gravity = user + gravity, negated into the Android convention
    np.testing.assert_allclose(acc, -(user + gravity), atol=1e-12)
    assert result.trip["device_id"] == "99dac4cb-d27e-4319-9e0e-5f9067ead1d7"
    assert result.trip["phone_model"] == "iPhone 12 Pro Max"
    gps = streams["gps"]
    assert within(gps["lat"], 47.12, 47.14)  # Styria, Austria
    assert within(gps["lon"], 15.20, 15.22)
    fixes = [r for r in records if r["sensor"] == "Location" and float(r["seconds_elapsed"]) > 0]
    np.testing.assert_array_equal(
        gps["vertical_accuracy"], [float(r["verticalAccuracy"]) for r in fixes]
    )
    # Barometer records (strings too): the one before the start is dropped, hPa kept as written
    baro = [r for r in records if r["sensor"] == "Barometer"]
    assert len(baro) == 6 and float(baro[0]["seconds_elapsed"]) < 0
    np.testing.assert_array_equal(
        streams["barometer"]["pressure"], [float(r["pressure"]) for r in baro[1:]]
    )
    np.testing.assert_allclose(
        streams["barometer"]["t"], seconds_from_ns_text([r["time"] for r in baro[1:]]), atol=1e-6
    )
    assert within(streams["barometer"]["pressure"], 927.6, 927.7)  # ~800 m above sea level


def test_json_export_is_too_short_for_a_trip_and_the_validator_says_why() -> None:
    """8 s and 3 fixes: a format fixture, not a drive; the contract's validator refuses it for
    that reason, not for its format."""
    doc = import_sensorlogger(JSON_EXPORT).trip
    with pytest.raises(TripError) as err:
        validated(doc)
    assert err.value.field.startswith("streams.")
    assert "fixes" in err.value.message or "needed" in err.value.message


def sensorlogger_json_from_zip(zip_path: Path) -> bytes:
    """The JSON export layout (one array, values as strings, grouped by sensor, a Metadata
    record, a stale all-zero first sample) built from the real iOS zip's CSVs."""
    records: list[dict[str, str]] = []
    meta = read_zip_csv(zip_path, "Metadata.csv")
    records.append({"sensor": "Metadata", **{k: v[0] for k, v in meta.items()}})
    for sensor in EXPORT_SENSORS:
        cols = read_zip_csv(zip_path, f"{sensor}.csv")
        first = {k: v[0] for k, v in cols.items()}
        stale = {k: ("0" if k not in ("time", "seconds_elapsed") else v) for k, v in first.items()}
        stale["time"] = str(int(first["time"]) - 328_883 * 10**9)
        stale["seconds_elapsed"] = "-328883.42717407225"
        records.append({"sensor": sensor, **stale})
        for i in range(len(cols["time"])):
            records.append({"sensor": sensor, **{k: v[i] for k, v in cols.items()}})
    return orjson.dumps(records)


def test_json_export_of_a_real_recording_matches_its_zip_and_validates(ios: Any) -> None:
    result = import_sensorlogger(sensorlogger_json_from_zip(IOS_ZIP))
    trip = validated(result.trip)
    assert len(trip.accelerometer) == len(ios.trip["streams"]["accelerometer"]["t"])
    for name in ("accelerometer", "gyroscope", "magnetometer"):
        for key in ("t", "x", "y", "z"):
            np.testing.assert_array_equal(
                result.trip["streams"][name][key], ios.trip["streams"][name][key]
            )
    for key in ("t", "pressure"):
        np.testing.assert_array_equal(
            result.trip["streams"]["barometer"][key], ios.trip["streams"]["barometer"][key]
        )
    assert trip.barometer is not None and len(trip.barometer) == 84
    np.testing.assert_array_equal(
        trip.gps.vertical_accuracy_m, ios.trip["streams"]["gps"]["vertical_accuracy"]
    )
    assert any("up to 328883 s" in n for n in result.notes)


# ---------------------------------------------------------------- Sensor Logger HTTP Push


def push_messages_from_zip(zip_path: Path, batch_s: float = 1.0) -> list[dict[str, Any]]:
    """HTTP Push bodies for the real iOS recording: one message per batch period, numbers as
    JSON numbers, no seconds_elapsed (PUSHING.md)."""
    samples: list[tuple[int, dict[str, Any]]] = []
    for sensor in EXPORT_SENSORS:
        cols = read_zip_csv(zip_path, f"{sensor}.csv")
        keys = [k for k in cols if k not in ("time", "seconds_elapsed")]
        for i, t in enumerate(cols["time"]):
            if float(cols["seconds_elapsed"][i]) < 0:
                continue  # push sends what is measured during the session
            values = {k: float(cols[k][i]) for k in keys}
            samples.append((int(t), {"name": sensor.lower(), "time": int(t), "values": values}))
    return push_batches(samples, "s-1", "dev-42", batch_s)


@pytest.fixture(scope="module")
def push_messages() -> list[dict[str, Any]]:
    return push_messages_from_zip(IOS_ZIP)


def assert_same_trip(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert a["trip_id"] == b["trip_id"] and a["device_id"] == b["device_id"]
    assert a["streams"].keys() == b["streams"].keys()
    for name, stream in a["streams"].items():
        assert stream.keys() == b["streams"][name].keys()
        for key, values in stream.items():
            np.testing.assert_array_equal(values, b["streams"][name][key])


def test_push_assembly_of_a_real_recording_validates_and_matches_the_export(
    push_messages: list[dict[str, Any]], ios: Any
) -> None:
    result = assemble_sensorlogger_push(push_messages)
    assert result.source_format == "sensorlogger-push"
    assert result.trip["device_id"] == "dev-42"
    trip = validated(result.trip)
    # the platform is told by the iOS-only location field, so the sign is converted
    assert any("altitudeAboveMeanSeaLevel is iOS-only" in n for n in result.notes)
    for name in ("accelerometer", "gyroscope", "magnetometer"):
        for key in ("t", "x", "y", "z"):
            np.testing.assert_allclose(
                result.trip["streams"][name][key], ios.trip["streams"][name][key], atol=1e-9
            )
    assert len(trip.gps) == len(ios.trip["streams"]["gps"]["t"])
    # barometer records {pressure, relativeAltitude}: the export's pressure at the export's times
    assert trip.barometer is not None
    for key in ("t", "pressure"):
        np.testing.assert_allclose(
            result.trip["streams"]["barometer"][key], ios.trip["streams"]["barometer"][key]
        )
    np.testing.assert_allclose(
        trip.gps.vertical_accuracy_m, ios.trip["streams"]["gps"]["vertical_accuracy"]
    )


def test_push_barometer_records_with_only_relative_altitude_make_no_pressure(
    push_messages: list[dict[str, Any]],
) -> None:
    messages = [
        {
            **m,
            "payload": [
                {**e, "values": {"relativeAltitude": e["values"]["relativeAltitude"]}}
                if e["name"] == "barometer"
                else e
                for e in m["payload"]
            ],
        }
        for m in push_messages
    ]
    result = assemble_sensorlogger_push(messages)
    without_barometer(result, RELATIVE_ALTITUDE_ONLY)


def test_push_malformed_barometer_samples_are_skipped_not_fatal(
    push_messages: list[dict[str, Any]],
) -> None:
    bad = [
        {"name": "barometer", "time": 1.5e18, "values": {"pressure": 1000.0}},
        {"name": "barometer", "time": push_messages[2]["payload"][0]["time"], "values": [1, 2]},
        {"name": "Barometer", "time": 17},  # no values at all
    ]
    extra = {"messageId": 9_000, "sessionId": "s-1", "deviceId": "dev-42", "payload": bad}
    result = assemble_sensorlogger_push([*push_messages, extra])
    assert (
        "push: skipped 3 malformed barometer samples (no 'values' object or no integer ns 'time')"
    ) in result.notes
    np.testing.assert_array_equal(
        result.trip["streams"]["barometer"]["pressure"],
        assemble_sensorlogger_push(push_messages).trip["streams"]["barometer"]["pressure"],
    )
    # a text pressure in one sample spoils the column: the trip goes without a barometer
    text = {"name": "barometer", "time": bad[1]["time"] + 1, "values": {"pressure": "high"}}
    result = assemble_sensorlogger_push([*push_messages, {**extra, "payload": [text]}])
    # the text sample's row among the session's barometer samples, sorted by time
    times = sorted(
        e["time"] for m in push_messages for e in m["payload"] if e["name"] == "barometer"
    )
    row = 2 + int(np.searchsorted(times, text["time"]))
    left_out = "not a number; the optional barometer stream is left out"
    without_barometer(
        result, f"push barometer: column 'pressure' row {row} holds 'high', {left_out}"
    )


def test_push_shuffled_and_repeated_messages_give_the_same_trip(
    push_messages: list[dict[str, Any]],
) -> None:
    ordered = assemble_sensorlogger_push(push_messages)
    rng = random.Random(7)
    messy = push_messages + rng.sample(push_messages, 25)  # retried deliveries
    rng.shuffle(messy)
    shuffled = assemble_sensorlogger_push(messy)
    assert_same_trip(ordered.trip, shuffled.trip)
    assert "push: ignored 25 repeated messages (same messageId and payload)" in shuffled.notes


def test_push_duplicate_samples_and_stale_cached_readings_are_dropped(
    push_messages: list[dict[str, Any]],
) -> None:
    ordered = assemble_sensorlogger_push(push_messages)
    first = push_messages[0]["payload"][0]
    stale = {
        "name": first["name"],
        "time": first["time"] - 328_883 * 10**9,
        "values": first["values"],
    }
    extra = [
        {"messageId": 10_000, "sessionId": "s-1", "deviceId": "dev-42", "payload": [stale]},
        # a later message repeating samples of an earlier one
        {**push_messages[3], "messageId": 10_001},
    ]
    result = assemble_sensorlogger_push(push_messages + extra)
    assert_same_trip_streams(ordered.trip, result.trip)
    n_repeated = sum(1 for e in push_messages[3]["payload"])
    assert f"push: dropped {n_repeated} exact duplicate samples" in result.notes
    assert any("leading samples more than 60 s before the rest" in n for n in result.notes)


def assert_same_trip_streams(a: dict[str, Any], b: dict[str, Any]) -> None:
    for name, stream in a["streams"].items():
        for key, values in stream.items():
            np.testing.assert_array_equal(values, b["streams"][name][key])


def test_push_from_two_sessions_is_refused(push_messages: list[dict[str, Any]]) -> None:
    other = {**push_messages[5], "sessionId": "s-2"}
    with pytest.raises(LoggerFormatError, match="2 sessions"):
        assemble_sensorlogger_push([*push_messages[:5], other])


# -------------------------------------------------------------- SensorLog, Austin + CAN


@pytest.fixture(scope="module")
def austin() -> Any:
    return import_sensorlog(AUSTIN_PHONE)


def test_sensorlog_local_times_are_put_on_utc(austin: Any) -> None:
    assert austin.source_format == "sensorlog-csv"
    assert detect_format(AUSTIN_PHONE) == "sensorlog-csv"
    # loggingTime "2018-04-08 10:31:37.097" has no zone; Austin in April is UTC-5 (CDT)
    assert austin.utc_offset_s == -5 * 3600
    trip = validated(austin.trip)
    start = utc(trip.accelerometer.t_s[0])
    assert start.isoformat().startswith("2018-04-08T15:31:37")
    assert 335 < trip.duration_s < 345  # README: 10:31:37 to 10:37:19
    # one clock: the first GPS fix precedes the first logged row by about a second
    assert 0 < trip.accelerometer.t_s[0] - trip.gps.t_s[0] < 2.0


def test_sensorlog_acceleration_in_g_becomes_android_m_per_s2(austin: Any) -> None:
    trip = validated(austin.trip)
    acc = trip.accelerometer
    assert 9.5 < acc.rate_hz < 10.5
    mag = np.linalg.norm(acc.xyz, axis=1)
    assert abs(np.median(mag) - GRAVITY_MPS2) < 0.02 * GRAVITY_MPS2
    raw = read_csv_file(AUSTIN_PHONE)
    ios_g = np.column_stack(
        [np.array(raw[f"accelerometerAcceleration{a}(G)"], float) for a in "XYZ"]
    )
    np.testing.assert_allclose(acc.xyz, -GRAVITY_MPS2 * ios_g, atol=1e-9)
    # mounted in landscape (deviceOrientation 4): iOS reads gravity +x, Android reacts -x
    assert cosine(acc.xyz.mean(axis=0), np.array([-1.0, 0.0, 0.0])) > 0.99
    gravity = np.column_stack([np.array(raw[f"motionGravity{a}(G)"], float) for a in "XYZ"])
    assert cosine(acc.xyz.mean(axis=0), gravity.mean(axis=0)) < -0.99


def test_sensorlog_gyroscope_turns_with_the_gnss_course(austin: Any) -> None:
    corr, gain = heading_check(validated(austin.trip), window_s=10.0, min_speed_mps=2.0)
    assert corr > 0.95
    assert 0.9 < gain < 1.1


def test_sensorlog_gps_is_in_austin_with_speeds_in_mps(austin: Any) -> None:
    gps = validated(austin.trip).gps
    assert len(gps) == 343
    assert within(gps.lat_deg, 30.30, 30.34)
    assert within(gps.lon_deg, -97.77, -97.73)
    assert 25.0 < np.nanmax(gps.speed_mps) < 30.0  # 62 mph on the CAN bus


@pytest.fixture(scope="module")
def can_speed(austin: Any) -> tuple[np.ndarray, np.ndarray]:
    return import_can_speed_csv(AUSTIN_CAR, "Speed (MPH)", "mph", utc_offset_s=austin.utc_offset_s)


def test_can_speed_in_mph_is_converted_and_merged_as_obd_speed(
    austin: Any, can_speed: tuple[np.ndarray, np.ndarray]
) -> None:
    t_s, speed_mps = can_speed
    raw = read_csv_file(AUSTIN_CAR)
    assert len(t_s) == len(raw["Time"]) == 4708
    np.testing.assert_allclose(speed_mps.max(), max(float(v) for v in raw["Speed (MPH)"]) * 0.44704)
    merged = merge_obd_speed(austin.trip, t_s, speed_mps)
    assert "obd_speed" not in austin.trip["streams"]  # the input is not modified
    trip = validated(merged)
    assert trip.obd_speed is not None and len(trip.obd_speed) > 4000
    # both logs on one clock: CAN speed and GPS Doppler speed agree within a m/s
    gps = trip.gps
    at_fix = np.interp(gps.t_s, trip.obd_speed.t_s, trip.obd_speed.speed_mps)
    assert np.nanmedian(np.abs(at_fix - gps.speed_mps)) < 1.0


def test_can_log_positions_agree_with_the_phone_once_on_one_clock(
    austin: Any, can_speed: tuple[np.ndarray, np.ndarray]
) -> None:
    t_s, _ = can_speed
    raw = read_csv_file(AUSTIN_CAR)
    lat = np.array(raw["Latitude / Y Position (Degrees)"], float)
    lon = np.array(raw["Longitude / X Position (Degrees)"], float)
    gps = validated(austin.trip).gps
    d_north = (np.interp(gps.t_s, t_s, lat) - gps.lat_deg) * 111_195.0
    d_east = (np.interp(gps.t_s, t_s, lon) - gps.lon_deg) * 111_195.0 * np.cos(np.deg2rad(30.3))
    assert np.median(np.hypot(d_north, d_east)) < 10.0


def test_can_log_without_a_zone_needs_the_offset_and_a_wrong_one_is_caught(austin: Any) -> None:
    with pytest.raises(LoggerFormatError, match="without a UTC offset; pass utc_offset_s"):
        import_can_speed_csv(AUSTIN_CAR)
    t_s, speed = import_can_speed_csv(AUSTIN_CAR, utc_offset_s=0.0)  # taken as UTC: 5 h off
    with pytest.raises(LoggerFormatError, match="not the same drive, or the clocks differ"):
        merge_obd_speed(austin.trip, t_s, speed)
    with pytest.raises(LoggerFormatError, match="check the unit"):
        import_can_speed_csv(AUSTIN_CAR, "Engine RPM", "m/s", utc_offset_s=-18000.0)


# ----------------------------------------------------------------- SensorLog, waterways


@pytest.fixture(scope="module")
def walk() -> Any:
    return import_sensorlog(SENSORLOG_ZIP)


def test_sensorlog_zip_reads_the_82_column_export(walk: Any) -> None:
    assert walk.source_format == "sensorlog-zip"
    assert detect_format(SENSORLOG_ZIP) == "sensorlog-zip"
    assert walk.utc_offset_s == -4 * 3600  # "2025-03-11T14:44:11.899-04:00"
    streams = walk.trip["streams"]
    acc_t = streams["accelerometer"]["t"]
    assert utc(acc_t[0]).isoformat().startswith("2025-03-11T18:44:11")
    assert (np.diff(acc_t) > 0).all()
    assert 16.0 < 1.0 / np.median(np.diff(acc_t)) < 17.5
    acc = xyz(streams["accelerometer"])
    # a walk: gravity is the mean, within 2 % of g, opposite to CoreMotion's gravity vector
    assert abs(np.linalg.norm(acc.mean(axis=0)) - GRAVITY_MPS2) < 0.02 * GRAVITY_MPS2
    raw = read_zip_csv(SENSORLOG_ZIP, "2025-03-11_14_44_11_my_iOS_device.csv")
    gravity = np.column_stack([np.array(raw[f"motionGravity{a}(G)"], float) for a in "XYZ"])
    assert cosine(acc.mean(axis=0), gravity.mean(axis=0)) < -0.99
    assert "magnetometer: motionMagneticField (calibrated)" in walk.notes
    assert walk.trip["device_id"].startswith("name-")


def test_sensorlog_altimeter_pressure_in_kpa_becomes_the_barometer_in_hpa(walk: Any) -> None:
    raw = read_zip_csv(SENSORLOG_ZIP, "2025-03-11_14_44_11_my_iOS_device.csv")
    stamps = {
        float(v): float(p)
        for v, p in zip(
            raw["altimeterTimestamp_sinceReboot(s)"], raw["altimeterPressure(kPa)"], strict=True
        )
    }
    baro = walk.trip["streams"]["barometer"]
    # one sample per distinct altimeter stamp (each is repeated in the rows until the next)
    assert len(baro["t"]) == len(stamps) == 650
    assert "barometer: 650 samples of altimeterPressure(kPa) in hPa" in walk.notes
    np.testing.assert_allclose(
        baro["pressure"], 10.0 * np.array([stamps[k] for k in sorted(stamps)])
    )
    assert within(baro["pressure"], 1000.0, 1003.0)  # 100.1 kPa
    # on the motion clock: spacing as stamped (~1 Hz), inside the walk's span
    np.testing.assert_allclose(np.diff(baro["t"]), np.diff(sorted(stamps)), atol=1e-6)
    acc_t = walk.trip["streams"]["accelerometer"]["t"]
    assert acc_t[0] - 5.0 < baro["t"][0] and baro["t"][-1] < acc_t[-1]
    assert 0.9 < 1.0 / np.median(np.diff(baro["t"])) < 1.0
    np.testing.assert_array_equal(walk.trip["streams"]["gps"]["vertical_accuracy"], 3.0)


def test_sensorlog_without_an_altimeter_has_no_barometer(austin: Any) -> None:
    assert "barometer" not in austin.trip["streams"]
    gps = validated(austin.trip).gps
    raw = read_csv_file(AUSTIN_PHONE)["locationVerticalAccuracy(m)"]
    assert np.isfinite(gps.vertical_accuracy_m).all()
    assert set(gps.vertical_accuracy_m) <= {float(v) for v in raw}


def test_sensorlog_zip_and_its_csv_are_the_same_trip(walk: Any) -> None:
    with zipfile.ZipFile(SENSORLOG_ZIP) as zf:
        name = next(n for n in zf.namelist() if n.endswith(".csv"))
        csv_bytes = zf.read(name)
    bare = import_sensorlog(csv_bytes)
    assert bare.source_format == "sensorlog-csv"
    assert bare.trip["trip_id"] == walk.trip["trip_id"]
    np.testing.assert_array_equal(
        bare.trip["streams"]["gyroscope"]["z"], walk.trip["streams"]["gyroscope"]["z"]
    )


def test_sensorlog_indoor_walk_has_too_few_fixes_and_the_validator_says_so(walk: Any) -> None:
    """Six fixes in the first 17 s of an 11-minute indoor walk (the fix then goes stale): the
    importer keeps them; the contract's validator refuses the trip for its GPS."""
    gps = walk.trip["streams"]["gps"]
    assert len(gps["t"]) == 6
    assert within(gps["lat"], 39.29, 39.30)
    assert "gps: 6 distinct fixes in 11578 rows" in walk.notes
    with pytest.raises(TripError) as err:
        validated(walk.trip)
    assert err.value.field.startswith("streams.gps")


# ------------------------------------------------------------------------- Torque Pro


def test_torque_alone_is_refused_for_its_missing_gyroscope() -> None:
    assert detect_format(TORQUE) == "torque-csv"
    for importer in (import_torque, import_file):
        with pytest.raises(LoggerFormatError) as err:
            importer(TORQUE)
        msg = str(err.value)
        assert msg.startswith("no gyroscope:")
        assert "2651 OBD speed samples" in msg and "obd_speed_from_torque()" in msg


def test_torque_obd_speed_is_converted_from_kmh_on_the_utc_clock() -> None:
    t_s, speed_mps = obd_speed_from_torque(TORQUE)
    assert len(t_s) == 2651 and (np.diff(t_s) > 0).all()
    # Device Time 23-Feb-2022 06:34:38 at GMT+08:00
    assert utc(t_s[0]).isoformat().startswith("2022-02-22T22:34:38")
    assert 43 < (t_s[-1] - t_s[0]) / 60 < 45
    np.testing.assert_allclose(speed_mps.max(), 105.0 / 3.6)
    raw = read_csv_file(TORQUE)
    gps_col = next(c for c in raw if c.strip() == "GPS Speed (Meters/second)")
    lat_col = next(c for c in raw if c.strip() == "Latitude")
    gps_speed = np.array([float(v) if v != "-" else np.nan for v in raw[gps_col]])
    obd = np.array([float(v) if v != "-" else np.nan for v in raw["Speed (OBD)(km/h)"]]) / 3.6
    moving = np.isfinite(gps_speed) & np.isfinite(obd) & (gps_speed > 3)
    assert np.median(np.abs(obd[moving] - gps_speed[moving])) < 1.0
    lat = np.array([float(v) for v in raw[lat_col] if v != "-"])
    assert within(lat, 2.8, 3.1)  # Klang Valley, Malaysia


def test_torque_speed_cannot_be_merged_into_another_drive(pune: Any) -> None:
    t_s, speed_mps = obd_speed_from_torque(TORQUE)
    with pytest.raises(LoggerFormatError, match="not the same drive"):
        merge_obd_speed(pune.trip, t_s, speed_mps)


# --------------------------------------------------------------------------- detection


@pytest.mark.parametrize(
    ("path", "expected"),
    [
        (PUNE, "sensorlogger-csv-dir"),
        (IOS_ZIP, "sensorlogger-zip"),
        (JSON_EXPORT, "sensorlogger-json"),
        (AUSTIN_PHONE, "sensorlog-csv"),
        (SENSORLOG_ZIP, "sensorlog-zip"),
        (TORQUE, "torque-csv"),
    ],
)
def test_detect_format_on_real_exports(path: Path, expected: str) -> None:
    assert detect_format(path) == expected


@pytest.mark.parametrize(
    ("path", "message"),
    [
        (PUNE / "Location.csv", "a single Sensor Logger CSV"),
        (AUSTIN_CAR, "unrecognized file"),
        (DATA / "sensorlogger-ios-waterways" / "SensorLogger_Location.csv.gz", "gzip"),
    ],
)
def test_detect_format_explains_what_it_cannot_import(path: Path, message: str) -> None:
    with pytest.raises(LoggerFormatError, match=message):
        detect_format(path)


def test_import_file_dispatches_to_the_right_reader(ios: Any, austin: Any) -> None:
    assert import_file(IOS_ZIP).trip["trip_id"] == ios.trip["trip_id"]
    assert import_file(AUSTIN_PHONE).source_format == "sensorlog-csv"
    assert import_file(IOS_ZIP.read_bytes(), trip_id="abc").trip["trip_id"] == "abc"
