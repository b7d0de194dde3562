"""`roadgrade import ...` as the console command runs it (a subprocess), on the real exports of
../shared/data: trip files that the contract's validator accepts, notes, progress, and errors
that are one line (a traceback only with --debug)."""

from __future__ import annotations

import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from shared_data import require_shared

from app.importers import import_sensorlogger
from app.trips import load_trip

IOS_ZIP = "sensorlogger-ios-waterways/SensorLogger-2025-04-28_22-04-35.zip"
PROJECT_ROOT = Path(__file__).resolve().parents[1]


def roadgrade(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "app", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
        env={"PYTHONPATH": str(PROJECT_ROOT), "PATH": "/usr/bin:/bin", "COLUMNS": "120"},
    )


def one_line_error(proc: subprocess.CompletedProcess[str], code: int = 1) -> str:
    assert proc.returncode == code, proc.stdout + proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ") and "Traceback" not in proc.stderr
    return lines[0]


def test_sensorlogger_zip_becomes_a_valid_trip_file(tmp_path: Path) -> None:
    export = require_shared(IOS_ZIP)
    out = tmp_path / "ios.json.gz"
    proc = roadgrade(
        "import", "sensorlogger", export, "--out", out, "--device-id", "p-1", cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr
    trip = load_trip(out)
    expected = import_sensorlogger(export, device_id="p-1").trip
    assert trip.trip_id == expected["trip_id"] and trip.device_id == "p-1"
    np.testing.assert_array_equal(trip.gyroscope.t_s, expected["streams"]["gyroscope"]["t"])
    assert f"sensorlogger-zip -> {out}" in proc.stdout
    assert "note: accelerometer: iOS sign convention negated to Android's" in proc.stdout
    assert "4/4" in proc.stdout  # the progress bar ran to its end
    # the real Barometer.csv (hPa, ~1 Hz) travels into the trip file
    assert trip.barometer is not None
    np.testing.assert_array_equal(
        trip.barometer.pressure_hpa, expected["streams"]["barometer"]["pressure"]
    )
    assert 1019.4 < trip.barometer.pressure_hpa.min() < trip.barometer.pressure_hpa.max() < 1019.7
    summary = next(ln for ln in proc.stdout.splitlines() if ln.strip().startswith("barometer"))
    assert summary.split()[1:3] == ["84", "samples"]
    np.testing.assert_array_equal(
        trip.gps.vertical_accuracy_m, expected["streams"]["gps"]["vertical_accuracy"]
    )


def test_without_out_the_file_is_named_after_the_trip(tmp_path: Path) -> None:
    export = require_shared(IOS_ZIP)
    proc = roadgrade("import", "auto", export, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    trip_id = import_sensorlogger(export).trip["trip_id"]
    assert load_trip(tmp_path / f"{trip_id}.json.gz").trip_id == trip_id


def test_auto_detects_a_sensorlog_csv(tmp_path: Path) -> None:
    export = require_shared("sensorlog-iphonex-canbus-austin/dataset1_phone.csv")
    proc = roadgrade("import", "auto", export, "--out", tmp_path / "a.json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("sensorlog-csv ->") or "sensorlog-csv ->" in proc.stdout
    trip = load_trip(tmp_path / "a.json")
    assert 9.5 < trip.accelerometer.rate_hz < 10.5  # the 10 Hz SensorLog export


def test_torque_alone_fails_with_the_importers_message(tmp_path: Path) -> None:
    torque = require_shared("torque-pro-tracklog-malaysia/trackLog.csv")
    line = one_line_error(roadgrade("import", "auto", torque, cwd=tmp_path))
    assert line.startswith("error: no gyroscope: Torque Pro's trackLog.csv")
    assert f"--obd {torque}" in line
    assert not list(tmp_path.iterdir())


def synthetic_torque_log(t_s: np.ndarray, speed_kmh: float, utc_offset_h: float) -> str:
    """A Torque Pro trackLog.csv on the phone's clock: local Device Time, zoned GPS Time."""
    rows = [
        " GPS Time, Device Time, Longitude, Latitude,GPS Speed (Meters/second),Speed (OBD)(km/h)"
    ]
    sign = "+" if utc_offset_h >= 0 else "-"
    hh, mm = divmod(round(abs(utc_offset_h) * 60), 60)
    for t in t_s:
        local = datetime.fromtimestamp(float(t) + utc_offset_h * 3600, UTC)
        gps = local.strftime(f"%a %b %d %H:%M:%S GMT{sign}{hh:02d}:{mm:02d} %Y")
        device = local.strftime("%d-%b-%Y %H:%M:%S.") + f"{local.microsecond // 1000:03d}"
        rows.append(f"{gps},{device},73.8,18.5,{speed_kmh / 3.6:.3f},{speed_kmh:.1f}")
    return "\n".join(rows) + "\n"


def test_obd_speed_of_a_torque_log_is_merged_into_the_phone_recording(tmp_path: Path) -> None:
    pune = require_shared("sensorlogger-android-pune")
    phone = import_sensorlogger(pune).trip
    t_imu = np.asarray(phone["streams"]["accelerometer"]["t"])
    t_obd = np.arange(np.ceil(t_imu[0]), np.floor(t_imu[-1]), 1.0)
    log = tmp_path / "trackLog.csv"
    log.write_text(synthetic_torque_log(t_obd, 36.0, 5.5))  # India, UTC+05:30
    out = tmp_path / "merged.json.gz"
    proc = roadgrade("import", "auto", pune, "--obd", log, "--out", out, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    trip = load_trip(out)
    assert trip.obd_speed is not None
    np.testing.assert_allclose(trip.obd_speed.t_s, t_obd, atol=1e-3)
    np.testing.assert_allclose(trip.obd_speed.speed_mps, 10.0)
    assert f"note: obd_speed: {t_obd.size} samples from trackLog.csv" in proc.stdout
    # a log of another drive is refused, in one line
    other = require_shared("torque-pro-tracklog-malaysia/trackLog.csv")
    line = one_line_error(roadgrade("import", "auto", pune, "--obd", other, cwd=tmp_path))
    assert "not the same drive" in line


def test_what_the_service_would_refuse_is_refused_here(tmp_path: Path) -> None:
    # Location.csv only: no accelerometer, no gyroscope
    s24 = require_shared("sensorlogger-android-s24-highway-location")
    line = one_line_error(roadgrade("import", "sensorlogger", s24, cwd=tmp_path))
    assert "no accelerometer and gyroscope" in line and "Gyroscope.csv is not in the export" in line
    # readable, but too short for the validator
    short = require_shared("sensorlogger-json-export-ios/2022-06-14_03-15-05.json")
    line = one_line_error(roadgrade("import", "auto", short, cwd=tmp_path))
    assert line.startswith("error: the converted trip would be refused by the service: streams.")
    assert not list(tmp_path.glob("*.json*"))


def test_debug_shows_the_traceback(tmp_path: Path) -> None:
    s24 = require_shared("sensorlogger-android-s24-highway-location")
    proc = roadgrade("--debug", "import", "sensorlogger", s24, cwd=tmp_path)
    assert proc.returncode != 0
    assert "Traceback" in proc.stderr and "LoggerFormatError" in proc.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("import", "sensorlogger", "missing.zip"), "'missing.zip' does not exist"),
        (("import", "nope"), "No such command 'nope'"),
    ],
)
def test_usage_errors_are_one_line_too(tmp_path: Path, args: tuple[str, ...], message: str) -> None:
    # usage errors keep click's exit code 2 (bad data is 1)
    assert message in one_line_error(roadgrade(*args, cwd=tmp_path), code=2)
