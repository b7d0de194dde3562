"""SensorLog (iOS app by Bernd Thomas): one wide CSV, one row per logging tick.

Facts this reader relies on (checked on two real exports in ../shared/data):

- Each row carries ``loggingTime(txt)`` (wall clock; with a UTC offset in current versions,
  without one in a 2018 export) and, per sensor, the sample's own time stamp: seconds since the
  phone booted for motion sensors (``accelerometerTimestamp_sinceReboot(s)``, ...), UNIX epoch
  seconds for location and heading (``locationTimestamp_since1970(s)``). The boot time is a
  constant offset, estimated as the median of loggingTime minus the motion stamp over all rows
  (spread under 0.03 s between the 1st and 99th percentile on the real files).
- A sensor slower than the logging rate repeats its last sample (same time stamp) in the next
  rows; a stale location fix is repeated for minutes. Repeated stamps are dropped.
- ``accelerometerAcceleration*(G)`` is the raw accelerometer *with* gravity, in g, in the iOS
  convention (lying flat it reads z = -1); ``motionUserAcceleration*(G)`` is without gravity
  and ``motionGravity*(G)`` is the gravity vector (they sum to the raw reading within 0.02 g).
  The contract wants m/s^2 in the Android convention: a = -9.80665 * reading.
- ``motionRotationRate*(rad/s)`` is CoreMotion's bias-corrected rotation rate,
  ``gyroRotation*(rad/s)`` the raw gyroscope; both right-handed like Android's. Checked on the
  Austin drive: the heading change integrated from the rate about the up axis (the negated
  gravity) matches minus the GPS course change over 10-s windows with correlation 0.99 and
  gain 0.97.
- ``altimeterPressure(kPa)`` is CoreMotion's CMAltimeter pressure in kPa (100.12 on the real
  walk), stamped by ``altimeterTimestamp_sinceReboot(s)`` on the motion clock and repeated in
  every row until the next sample (~1 Hz); converted to hPa. ``locationVerticalAccuracy(m)``
  is CoreLocation's 1-sigma altitude accuracy (negative: altitude invalid).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from app.importers.archive import (
    DEFAULT_LIMITS,
    ArchiveLimits,
    file_digest,
    is_archive,
    open_export,
    read_limited,
    source_label,
)
from app.importers.result import (
    ImportResult,
    LoggerFormatError,
    build_trip,
    choose_device_id,
    content_trip_id,
    gps_stream,
    left_out_note,
    require_streams,
    vector_stream,
)
from app.importers.tables import Table, decode_text, parse_csv
from app.importers.timebase import (
    infer_utc_offset_s,
    note_gaps,
    parse_local_times,
    sort_unique,
)
from app.trips.model import GRAVITY_MPS2

LOGGING_TIME = "loggingTime(txt)"


class _Row:
    """The table's columns looked up by header stem, with motion stamps mapped to epoch.

    Units are written with non-ASCII signs (``(°)``, ``(µT)``) whose encoding has varied, so a
    column is found by its stem, the part of the header before the unit in parentheses.
    """

    def __init__(self, table: Table) -> None:
        self.table = table
        self.stems = {name.split("(", 1)[0]: name for name in table.columns}
        self.boot_s: float | None = None

    def has(self, stem: str) -> bool:
        return stem in self.stems

    def floats(self, stem: str) -> np.ndarray:
        return self.table.floats(self.stems[stem])

    def optional(self, stem: str) -> np.ndarray:
        return self.floats(stem) if self.has(stem) else np.full(self.table.n_rows, np.nan)

    def uptime_epoch(self, stem: str) -> np.ndarray | None:
        """A since-reboot stamp column as epoch seconds (NaN before the sensor started)."""
        if not self.has(stem) or self.boot_s is None:
            return None
        t = self.floats(stem)
        return np.where(t > 0, t + self.boot_s, np.nan)

    def vector(self, prefix: str) -> np.ndarray | None:
        """(n, 3) columns ``{prefix}X``, ``{prefix}Y``, ``{prefix}Z``, or None."""
        stems = [f"{prefix}{axis}" for axis in "XYZ"]
        if not all(self.has(s) for s in stems):
            return None
        return np.column_stack([self.floats(s) for s in stems])


def import_sensorlog(
    source: str | Path | bytes,
    *,
    trip_id: str | None = None,
    device_id: str | None = None,
    utc_offset_s: float | None = None,
    limits: ArchiveLimits = DEFAULT_LIMITS,
) -> ImportResult:
    """Convert a SensorLog CSV (or a zip holding one) to a ``roadgrade.trip/v1`` document.

    Parameters
    ----------
    source : the CSV or zip, as a path or bytes.
    trip_id : defaults to an id derived from the content.
    device_id : defaults to a hash of the ``deviceID(txt)`` name the user gave the phone.
    utc_offset_s : local time minus UTC in seconds, only needed when ``loggingTime`` carries no
        offset and no epoch column allows inferring it.
    limits : size and compression bounds.

    Raises
    ------
    LoggerFormatError
        when the file is not a SensorLog export or lacks accelerometer, gyroscope or location.
    """
    text, label, digest, source_format, notes = _read_source(source, limits)
    table = parse_csv(text, label, notes=notes)
    table.require(LOGGING_TIME)
    row = _Row(table)
    epoch_log_s, offset_s = _logging_epoch(row, utc_offset_s, notes)
    row.boot_s = _boot_offset(row, epoch_log_s, notes)
    streams: dict[str, dict[str, np.ndarray]] = {}
    for stream_name, read in (
        ("accelerometer", _accelerometer),
        ("gyroscope", _gyroscope),
        ("magnetometer", _magnetometer),
        ("gps", _location),
        ("barometer", _barometer),
    ):
        stream = read(row, notes)
        if stream is not None:
            streams[stream_name] = stream
    require_streams(
        streams,
        {
            "accelerometer": "no accelerometerAcceleration or motionUserAcceleration + "
            "motionGravity samples in the file",
            "gyroscope": "no motionRotationRate or gyroRotation samples in the file",
            "gps": "no locationTimestamp_since1970 / locationLatitude / locationLongitude fixes",
        },
    )
    name = None
    if row.has("deviceID"):
        names = sorted({v.strip() for v in table.columns[row.stems["deviceID"]] if v.strip()})
        name = names[0] if names else None
    return ImportResult(
        trip=build_trip(
            trip_id=trip_id or content_trip_id(source_format, digest),
            device_id=choose_device_id(
                device_id, recorded_id=None, device_name=name, digest=digest, notes=notes
            ),
            streams=streams,
        ),
        notes=notes,
        source_format=source_format,
        utc_offset_s=offset_s,
    )


def _read_source(
    source: str | Path | bytes, limits: ArchiveLimits
) -> tuple[str, str, str, str, list[str]]:
    """(csv text, label, content digest, source format, notes) from a CSV or a zip of one."""
    if is_archive(source):
        files = open_export(source, limits)
        csvs = [n for n in files.names if n.lower().endswith(".csv")]
        logs = [n for n in csvs if LOGGING_TIME.encode() in files.peek(n, 512)]
        if len(logs) != 1:
            raise LoggerFormatError(
                f"{files.label}: expected one SensorLog CSV (header starting with "
                f"{LOGGING_TIME}), found {len(logs)} among {len(csvs)} CSV files"
            )
        text = decode_text(files.read(logs[0]), logs[0])
        label = logs[0].rsplit("/", 1)[-1]
        return text, label, files.digest(), "sensorlog-zip", list(files.notes)
    data = read_limited(source, limits, "SensorLog CSV")
    label = source_label(source)
    return decode_text(data, label), label, file_digest(data), "sensorlog-csv", []


def _logging_epoch(
    row: _Row, utc_offset_s: float | None, notes: list[str]
) -> tuple[np.ndarray, float]:
    """loggingTime as epoch seconds, and the local clock's UTC offset."""
    local_s, stated = parse_local_times(row.table.columns[LOGGING_TIME], LOGGING_TIME)
    if np.isfinite(stated).mean() > 0.5:
        offset = float(np.nanmedian(stated))
        return local_s - np.where(np.isfinite(stated), stated, offset), offset
    if utc_offset_s is None:
        epochs = [row.floats(stem) for stem in row.stems if stem.endswith("_since1970")]
        if not epochs:
            raise LoggerFormatError(
                f"{LOGGING_TIME} holds local times without a UTC offset and the file has no "
                "*_since1970 column to infer it from; pass utc_offset_s"
            )
        # every epoch stamp is at or before its row's logging time: the latest one is freshest
        stamps = np.column_stack(epochs)
        stamps[~(stamps > 0)] = np.nan
        freshest = np.full(stamps.shape[0], np.nan)
        has_any = np.isfinite(stamps).any(axis=1)
        freshest[has_any] = np.nanmax(stamps[has_any], axis=1)
        utc_offset_s = infer_utc_offset_s(local_s, freshest, LOGGING_TIME)
        notes.append(
            f"{LOGGING_TIME} has no UTC offset: UTC{utc_offset_s / 3600:+.2f} h inferred from "
            "the epoch time stamps"
        )
    return local_s - utc_offset_s, float(utc_offset_s)


_UPTIME_STEMS = (
    "accelerometerTimestamp_sinceReboot",
    "motionTimestamp_sinceReboot",
    "gyroTimestamp_sinceReboot",
    "magnetometerTimestamp_sinceReboot",
)


def _boot_offset(row: _Row, epoch_log_s: np.ndarray, notes: list[str]) -> float | None:
    """Epoch time of the phone's boot: median over rows of loggingTime minus a motion stamp.

    All since-reboot stamps share the boot clock, so one offset keeps accelerometer and
    gyroscope exactly aligned with each other.
    """
    for stem in _UPTIME_STEMS:
        if not row.has(stem):
            continue
        uptime = row.floats(stem)
        ok = np.isfinite(uptime) & (uptime > 0) & np.isfinite(epoch_log_s)
        if not ok.any():
            continue
        diff = epoch_log_s[ok] - uptime[ok]
        lo, hi = np.percentile(diff, [1, 99])
        notes.append(
            f"motion time stamps (seconds since reboot) mapped to epoch by one offset from "
            f"{int(ok.sum())} rows (1st-99th percentile spread {hi - lo:.3f} s)"
        )
        return float(np.median(diff))
    return None


def _series(
    t_s: np.ndarray, xyz: np.ndarray, label: str, notes: list[str]
) -> dict[str, np.ndarray] | None:
    ok = np.isfinite(t_s) & np.isfinite(xyz).all(axis=1)
    t_s, (xyz,) = sort_unique(t_s[ok], [xyz[ok]], label, notes)
    note_gaps(t_s, label, notes)
    return vector_stream(t_s, xyz) if t_s.size else None


def _accelerometer(row: _Row, notes: list[str]) -> dict[str, np.ndarray] | None:
    t_raw, raw = (
        row.uptime_epoch("accelerometerTimestamp_sinceReboot"),
        row.vector("accelerometerAcceleration"),
    )
    if t_raw is not None and raw is not None:
        notes.append("accelerometer: accelerometerAcceleration in g, iOS sign -> m/s^2, Android")
        return _series(t_raw, -GRAVITY_MPS2 * raw, "accelerometer", notes)
    t_mot = row.uptime_epoch("motionTimestamp_sinceReboot")
    user, gravity = row.vector("motionUserAcceleration"), row.vector("motionGravity")
    if t_mot is not None and user is not None and gravity is not None:
        notes.append(
            "accelerometer: motionUserAcceleration + motionGravity in g, iOS sign -> m/s^2"
        )
        return _series(t_mot, -GRAVITY_MPS2 * (user + gravity), "accelerometer", notes)
    return None


def _gyroscope(row: _Row, notes: list[str]) -> dict[str, np.ndarray] | None:
    t_mot, rate = row.uptime_epoch("motionTimestamp_sinceReboot"), row.vector("motionRotationRate")
    if t_mot is not None and rate is not None:
        notes.append("gyroscope: motionRotationRate (CoreMotion's bias-corrected rate)")
        return _series(t_mot, rate, "gyroscope", notes)
    t_raw, raw = row.uptime_epoch("gyroTimestamp_sinceReboot"), row.vector("gyroRotation")
    if t_raw is not None and raw is not None:
        notes.append("gyroscope: gyroRotation (raw, bias not removed)")
        return _series(t_raw, raw, "gyroscope", notes)
    return None


def _magnetometer(row: _Row, notes: list[str]) -> dict[str, np.ndarray] | None:
    """CoreMotion's calibrated field where it has one, else the raw magnetometer, in uT."""
    t_mot, field = (
        row.uptime_epoch("motionTimestamp_sinceReboot"),
        row.vector("motionMagneticField"),
    )
    if t_mot is not None and field is not None:
        # an uncalibrated device-motion field reads 0, 0, 0 with accuracy -1
        valid = np.any(field != 0, axis=1)
        if row.has("motionMagneticFieldCalibrationAccuracy"):
            valid &= row.floats("motionMagneticFieldCalibrationAccuracy") >= 0
        if valid.mean() > 0.5:
            notes.append("magnetometer: motionMagneticField (calibrated)")
            return _series(np.where(valid, t_mot, np.nan), field, "magnetometer", notes)
    t_raw, raw = row.uptime_epoch("magnetometerTimestamp_sinceReboot"), row.vector("magnetometer")
    if t_raw is not None and raw is not None:
        notes.append("magnetometer: raw magnetometer (hard-iron bias not removed)")
        return _series(t_raw, raw, "magnetometer", notes)
    return None


# hPa per unit of the altimeter's pressure column
_PRESSURE_UNITS = {"kPa": 10.0, "hPa": 1.0, "mbar": 1.0, "Pa": 0.01}


def _barometer(row: _Row, notes: list[str]) -> dict[str, np.ndarray] | None:
    """``altimeterPressure`` as the optional barometer stream in hPa; a column that cannot be
    read leaves the trip without a barometer (noted), it never fails the import."""
    if not row.has("altimeterPressure"):
        return None
    header = row.stems["altimeterPressure"]
    unit = header[len("altimeterPressure") :].strip("()")
    try:
        t_s = row.uptime_epoch("altimeterTimestamp_sinceReboot")
        if t_s is None:
            notes.append(
                f"barometer: {header} without altimeterTimestamp_sinceReboot on the motion "
                "clock; no barometer stream"
            )
            return None
        pressure = row.floats("altimeterPressure")
    except LoggerFormatError as exc:
        notes.append(left_out_note(exc, "barometer"))
        return None
    factor = _PRESSURE_UNITS.get(unit)
    if factor is None:
        factor = 1.0
        notes.append(f"barometer: unknown unit in {header!r}; its values are passed on as they are")
    ok = np.isfinite(t_s) & np.isfinite(pressure)
    # each sample is repeated in the rows until the next one: repeats are not notable
    t_s, (pressure,) = sort_unique(t_s[ok], [pressure[ok] * factor], "barometer", [])
    if t_s.size == 0:
        notes.append(f"barometer: no samples in {header}")
        return None
    notes.append(f"barometer: {t_s.size} samples of {header} in hPa")
    return {"t": t_s, "pressure": pressure}


def _location(row: _Row, notes: list[str]) -> dict[str, np.ndarray] | None:
    needed = ("locationTimestamp_since1970", "locationLatitude", "locationLongitude")
    if not all(row.has(n) for n in needed):
        return None
    t_s = row.floats("locationTimestamp_since1970")
    lat, lon = row.floats("locationLatitude"), row.floats("locationLongitude")
    speed, course = row.optional("locationSpeed"), row.optional("locationCourse")
    accuracy = row.optional("locationHorizontalAccuracy")
    altitude = row.optional("locationAltitude")
    vertical = row.optional("locationVerticalAccuracy")
    ok = np.isfinite(t_s) & (t_s > 0) & np.isfinite(lat) & np.isfinite(lon)
    # CoreLocation: a negative horizontal accuracy means the coordinates are invalid
    invalid = ok & (accuracy < 0)
    if invalid.any():
        notes.append(f"gps: dropped {int(invalid.sum())} rows with negative horizontal accuracy")
    ok &= ~invalid
    speed[speed < 0] = np.nan
    course[course < 0] = np.nan
    vertical[vertical <= 0] = np.nan  # CoreLocation: negative = altitude invalid
    n_rows = int(ok.sum())
    # in the order of gps_stream's arguments
    cols = [c[ok] for c in (lat, lon, speed, course, accuracy, altitude, vertical)]
    # a fix is repeated in every row until the next one arrives: repeats are not notable
    t_s, cols = sort_unique(t_s[ok], cols, "gps", [])
    if t_s.size == 0:
        return None
    notes.append(f"gps: {t_s.size} distinct fixes in {n_rows} rows")
    notes.append("gps.altitude: locationAltitude (CoreLocation, above mean sea level)")
    return gps_stream(t_s, *cols)
