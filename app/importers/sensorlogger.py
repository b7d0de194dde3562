"""Sensor Logger (tszheichoi, Android and iOS): zip export, folder of CSVs and JSON export.

Facts this reader relies on (awesome-sensor-logger UNITS.md, COORDINATES.md, CROSSPLATFORM.md,
checked against real exports in ../shared/data):

- ``time`` is integer UTC epoch nanoseconds; ``seconds_elapsed`` is seconds since the start and
  is negative for buffered samples from before it (one real iOS export starts with all-zero
  samples 328,883 s, i.e. four days, old). Those samples are dropped.
- ``Accelerometer.csv`` is acceleration *without* gravity on both platforms. Android also writes
  ``TotalAcceleration.csv`` (with gravity); on iOS acceleration with gravity is Accelerometer +
  Gravity. Measured on the iOS export: (Accelerometer + Gravity) / g matches
  AccelerometerUncalibrated (in g) to 0.03 g, so the sum is the raw accelerometer.
- iOS reports acceleration and gravity with the opposite sign of Android (lying flat: gravity
  -z on iOS, +z on Android) unless "Standardise Units & Frames" was on (Metadata
  ``standardisation``); the contract follows Android, so iOS values are negated.
- Gyroscope: rad/s, right-handed, counter-clockwise positive on both platforms. Checked on the
  iOS export: the gravity vector's rate of change equals -omega x g with correlation 0.999 and
  gain 0.99 (a left-handed gyroscope would give -1). Magnetometer: uT, a physical field vector on
  both platforms (its dip below the horizon comes out at +25 deg on the Android export from Pune
  and positive on the iOS one, as the geomagnetic field requires north of the equator).
- Location ``speed``, ``bearing``, ``horizontalAccuracy`` are invalid when negative;
  ``verticalAccuracy`` (metres, 1-sigma of ``altitude``; Android 1.28 and iOS, not Android
  1.12) too, and Android writes 0 for a fix without one.
- ``Barometer.csv`` (``time,seconds_elapsed,relativeAltitude,pressure``): ``pressure`` in hPa
  (the real iOS export reads 1019.5 indoors in Baltimore, ~1 Hz); iOS adds ``relativeAltitude``,
  CoreMotion's height change since the start, which is derived from the pressure and not
  imported. The barometer is optional: a Barometer.csv that cannot be read leaves the trip
  without it (and says why), it never fails the import.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import orjson

from app.importers.archive import (
    DEFAULT_LIMITS,
    ArchiveLimits,
    file_digest,
    head_bytes,
    is_archive,
    locate,
    open_export,
    read_limited,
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
from app.importers.tables import Table, decode_text, parse_csv, records_to_table
from app.importers.timebase import epoch_s_from_ns, note_gaps, sort_unique
from app.trips.model import GRAVITY_MPS2

# The only files read from an export; everything else in it (audio, camera frames, other
# sensors) is left untouched.
SENSOR_FILES = (
    "Accelerometer",
    "Gravity",
    "TotalAcceleration",
    "AccelerometerUncalibrated",
    "Gyroscope",
    "GyroscopeUncalibrated",
    "Magnetometer",
    "Location",
    "Barometer",
    "Metadata",
)
# Sensors the trip can do without: a file or samples of theirs that cannot be read are left
# out with a note, never a reason to refuse the export.
OPTIONAL_SENSORS = frozenset({"Barometer"})
PLATFORMS = ("android", "ios")
# A stream whose first samples lie this far before the next one holds cached readings from an
# earlier session (only used where there is no seconds_elapsed to tell, i.e. HTTP Push).
STALE_GAP_S = 60.0


@dataclass
class SensorLoggerData:
    """One recording as tables keyed by sensor (file stem), plus its metadata row."""

    tables: dict[str, Table]
    metadata: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def import_sensorlogger(
    source: str | Path | bytes,
    *,
    trip_id: str | None = None,
    device_id: str | None = None,
    platform: str | None = None,
    limits: ArchiveLimits = DEFAULT_LIMITS,
) -> ImportResult:
    """Convert a Sensor Logger export to a ``roadgrade.trip/v1`` document.

    Parameters
    ----------
    source : the zip export (path or the upload's bytes; an iOS zip has one top folder), a
        folder holding the CSVs, or the JSON export (path or bytes).
    trip_id : defaults to an id derived from the content, stable across re-imports.
    device_id : defaults to Metadata's ``device id`` (Android), else a hash of the device name.
    platform : ``"ios"`` or ``"android"``; needed only when the export has no Metadata and the
        platform cannot be told from the files (the sign convention depends on it).
    limits : size and compression bounds for reading the upload.

    Raises
    ------
    LoggerFormatError
        when the export is unreadable or lacks accelerometer, gyroscope or location data.
    """
    if is_archive(source):
        fmt = "sensorlogger-zip" if head_bytes(source, 2) == b"PK" else "sensorlogger-csv-dir"
        return _import_files(source, fmt, trip_id, device_id, platform, limits)
    if head_bytes(source, 64).lstrip()[:1] in (b"[", b"{"):
        data = read_limited(source, limits, "JSON export")
        return _import_json_bytes(data, trip_id, device_id, platform, limits)
    raise LoggerFormatError(
        "not a Sensor Logger export: expected a zip archive, a folder of CSVs or the JSON export"
    )


def _import_files(
    source: str | Path | bytes,
    source_format: str,
    trip_id: str | None,
    device_id: str | None,
    platform: str | None,
    limits: ArchiveLimits,
) -> ImportResult:
    files = open_export(source, limits)
    notes = list(files.notes)
    found = locate(files, [f"{s}.csv" for s in SENSOR_FILES])
    if not found:
        raise LoggerFormatError(
            f"{files.label}: no Sensor Logger CSV files (Accelerometer.csv, Gyroscope.csv, "
            "Location.csv, ...) in the export"
        )
    tables: dict[str, Table] = {}
    metadata: dict[str, str] = {}
    for fname, member in sorted(found.items()):
        stem = fname[: -len(".csv")]
        try:
            text = decode_text(files.read(member), fname)
            table = parse_csv(text, fname, notes=notes) if text.strip() else None
        except LoggerFormatError as exc:
            if stem not in OPTIONAL_SENSORS:
                raise
            notes.append(left_out_note(exc, stem.lower()))
            continue
        if table is None:
            notes.append(f"{fname} is empty")
            continue
        if stem == "Metadata":
            metadata = _metadata_row(table, notes)
        else:
            tables[stem] = table
    data = SensorLoggerData(tables, metadata, notes)
    return convert(
        data,
        source_format=source_format,
        digest=files.digest(),
        trip_id=trip_id,
        device_id=device_id,
        platform=platform,
        missing_where=_csv_missing_where(found),
    )


def _metadata_row(table: Table, notes: list[str]) -> dict[str, str]:
    if table.n_rows == 0:
        notes.append("Metadata.csv has no data row")
        return {}
    rows = {tuple(col[i] for col in table.columns.values()) for i in range(table.n_rows)}
    if len(rows) > 1:
        notes.append(f"Metadata.csv has {table.n_rows} different rows; the first one is used")
    return {k: v[0].strip() for k, v in table.columns.items()}


def _join(names: list[str]) -> str:
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"


def _csv_missing_where(found: Mapping[str, str]) -> dict[str, str]:
    """What the export lacks, per required stream, for the error message (`found`: the CSV
    files present)."""

    def explain(*names: str) -> str:
        absent = [n for n in names if n not in found]
        if len(absent) == len(names):
            return f"{_join(absent)} {'is' if len(absent) == 1 else 'are'} not in the export"
        present = [n for n in names if n in found]
        return f"{_join(present)} {'holds' if len(present) == 1 else 'hold'} no usable samples"

    if "Accelerometer.csv" in found and "Gravity.csv" not in found:
        acc = "Gravity.csv is not in the export and Accelerometer.csv is without gravity"
    else:
        acc = explain("TotalAcceleration.csv", "Accelerometer.csv", "Gravity.csv")
    return {
        "accelerometer": acc,
        "gyroscope": explain("Gyroscope.csv"),
        "gps": explain("Location.csv"),
    }


def _import_json_bytes(
    data: bytes,
    trip_id: str | None,
    device_id: str | None,
    platform: str | None,
    limits: ArchiveLimits,
) -> ImportResult:
    if len(data) > limits.max_total_bytes:
        raise LoggerFormatError("JSON export: larger than the upload limit")
    try:
        doc = orjson.loads(data)
    except orjson.JSONDecodeError as exc:
        raise LoggerFormatError(f"JSON export: not valid JSON ({exc})") from exc
    if not isinstance(doc, list):
        raise LoggerFormatError(
            "JSON export: expected an array of records with a 'sensor' field, "
            f"got a JSON {type(doc).__name__}"
        )
    groups: dict[str, list[dict[str, object]]] = {}
    metadata: dict[str, str] = {}
    for i, rec in enumerate(doc):
        if not isinstance(rec, dict) or not isinstance(rec.get("sensor"), str):
            raise LoggerFormatError(f"JSON export: record {i} is not an object with a 'sensor'")
        sensor = rec["sensor"]
        if sensor == "Metadata":
            metadata = {k: str(v).strip() for k, v in rec.items() if k != "sensor"}
        elif sensor in SENSOR_FILES:
            groups.setdefault(sensor, []).append({k: v for k, v in rec.items() if k != "sensor"})
    tables = {s: records_to_table(recs, f"{s} records") for s, recs in groups.items()}
    where = {
        "accelerometer": "the export has no Accelerometer/Gravity or TotalAcceleration records",
        "gyroscope": "the export has no Gyroscope records",
        "gps": "the export has no Location records",
    }
    return convert(
        SensorLoggerData(tables, metadata),
        source_format="sensorlogger-json",
        digest=file_digest(data),
        trip_id=trip_id,
        device_id=device_id,
        platform=platform,
        missing_where=where,
    )


def resolve_platform(data: SensorLoggerData, platform: str | None, notes: list[str]) -> str:
    """``"ios"`` or ``"android"``: given, stated by Metadata, or told by platform-only files."""
    if platform is not None:
        p = platform.strip().lower()
        if p not in PLATFORMS:
            raise LoggerFormatError(f"platform must be 'ios' or 'android', got {platform!r}")
        return p
    stated = data.metadata.get("platform", "").strip().lower()
    if stated in PLATFORMS:
        return stated
    if "TotalAcceleration" in data.tables:
        notes.append("no platform stated: TotalAcceleration is Android-only, read as Android")
        return "android"
    loc = data.tables.get("Location")
    if loc is not None and loc.has("altitudeAboveMeanSeaLevel"):
        notes.append("no platform stated: Location's altitudeAboveMeanSeaLevel is iOS-only")
        return "ios"
    raise LoggerFormatError(
        "cannot tell whether this recording comes from iOS or Android (no Metadata with a "
        "platform, no platform-specific file); the acceleration sign convention differs, so "
        "pass platform='ios' or platform='android'"
    )


def convert(
    data: SensorLoggerData,
    *,
    source_format: str,
    digest: str,
    trip_id: str | None,
    device_id: str | None,
    platform: str | None,
    missing_where: Mapping[str, str],
    stale_by_gap: bool = False,
) -> ImportResult:
    """Turn Sensor Logger tables (from CSV, JSON or HTTP Push) into a trip document."""
    notes = list(data.notes)
    plat = resolve_platform(data, platform, notes)
    standardised = data.metadata.get("standardisation", "").strip().lower() == "true"
    vectors = _Vectors(data.tables, notes, stale_by_gap)
    streams: dict[str, dict[str, np.ndarray]] = {}
    acc = _acceleration_with_gravity(vectors, plat, standardised, notes)
    if acc is not None:
        streams["accelerometer"] = vector_stream(*acc)
    gyro = vectors.get("Gyroscope")
    if gyro is None and (gyro := vectors.get("GyroscopeUncalibrated")) is not None:
        notes.append("gyroscope: only GyroscopeUncalibrated was recorded; its bias is not removed")
    if gyro is not None:
        streams["gyroscope"] = vector_stream(*gyro)
    mag = vectors.get("Magnetometer")
    if mag is not None:
        streams["magnetometer"] = vector_stream(*mag)
    loc = data.tables.get("Location")
    if loc is not None:
        gps = _location(loc, plat, notes, stale_by_gap)
        if gps is not None:
            streams["gps"] = gps
    baro = data.tables.get("Barometer")
    if baro is not None:
        pressure = _barometer(baro, notes, stale_by_gap)
        if pressure is not None:
            streams["barometer"] = pressure
    require_streams(streams, missing_where)
    device_name = data.metadata.get("device name") or None
    return ImportResult(
        trip=build_trip(
            trip_id=trip_id or content_trip_id(source_format, digest),
            device_id=choose_device_id(
                device_id,
                recorded_id=data.metadata.get("device id"),
                device_name=device_name,
                digest=digest,
                notes=notes,
            ),
            phone_model=device_name,
            streams=streams,
        ),
        notes=notes,
        source_format=source_format,
    )


def _times(
    table: Table, name: str, notes: list[str], stale_by_gap: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Epoch seconds of each row and the mask of rows to keep (not stale, not pre-start)."""
    table.require("time")
    t_s = epoch_s_from_ns(table.ns_ints("time"))
    keep = np.ones(t_s.size, dtype=bool)
    if table.has("seconds_elapsed"):
        elapsed = table.floats("seconds_elapsed")
        stale = elapsed < 0
        if stale.any():
            notes.append(
                f"{name}: dropped {int(stale.sum())} samples with negative seconds_elapsed "
                f"(buffered before the recording started, up to {-float(elapsed.min()):.0f} s)"
            )
            keep &= ~stale
    elif stale_by_gap and t_s.size > 1:
        order = np.argsort(t_s, kind="stable")
        big = np.flatnonzero(np.diff(t_s[order]) > STALE_GAP_S)
        # only a gap among the first few samples marks cached readings; later gaps are outages
        lead = big[big < 10]
        if lead.size:
            cut = int(lead[-1]) + 1
            notes.append(
                f"{name}: dropped {cut} leading samples more than {STALE_GAP_S:.0f} s before the "
                "rest (cached readings from before the recording)"
            )
            keep[order[:cut]] = False
    return t_s, keep


def _table_series(
    table: Table, name: str, columns: tuple[str, ...], notes: list[str], stale_by_gap: bool
) -> tuple[np.ndarray, np.ndarray] | None:
    """(n,) epoch seconds and (n, k) values of `columns`, rows with all k values only, sorted,
    one per time stamp; None (noted) when no row is usable."""
    table.require("time", *columns)
    if table.n_rows == 0:
        notes.append(f"{name}: no samples")
        return None
    t_s, keep = _times(table, name, notes, stale_by_gap)
    values = np.column_stack([table.floats(k) for k in columns])
    finite = np.isfinite(values).all(axis=1)
    if not finite[keep].all():
        notes.append(f"{name}: dropped {int((~finite[keep]).sum())} samples with empty values")
    keep &= finite
    t_s, (values,) = sort_unique(t_s[keep], [values[keep]], name, notes)
    if t_s.size == 0:
        notes.append(f"{name}: no usable samples")
        return None
    note_gaps(t_s, name, notes)
    return t_s, values


def _vector_series(
    table: Table, name: str, notes: list[str], stale_by_gap: bool
) -> tuple[np.ndarray, np.ndarray] | None:
    return _table_series(table, name, ("x", "y", "z"), notes, stale_by_gap)


def _barometer(table: Table, notes: list[str], stale_by_gap: bool) -> dict[str, np.ndarray] | None:
    """The ``barometer`` stream ``{t, pressure}`` (hPa) of Barometer.csv, or None with a note:
    an unreadable barometer costs the trip its barometer, never the import."""

    def has_values(column: str) -> bool:
        return table.has(column) and any(c.strip() for c in table.columns[column])

    if not has_values("pressure"):
        if has_values("relativeAltitude"):
            notes.append(
                "Barometer: relativeAltitude without pressure; no barometer stream (a pressure "
                "is not made up from a height change)"
            )
        else:
            notes.append("Barometer: no pressure values; no barometer stream")
        return None
    try:
        got = _table_series(table, "Barometer", ("pressure",), notes, stale_by_gap)
    except LoggerFormatError as exc:
        notes.append(left_out_note(exc, "barometer"))
        return None
    if got is None:
        return None
    t_s, values = got
    return {"t": t_s, "pressure": np.ascontiguousarray(values[:, 0])}


class _Vectors:
    """The recording's three-axis sensors, each converted when first asked for.

    Only the files that end up in the trip are converted, so notes about gaps or dropped
    samples concern the streams the user will get.
    """

    def __init__(self, tables: Mapping[str, Table], notes: list[str], stale_by_gap: bool):
        self._tables = tables
        self._notes = notes
        self._stale_by_gap = stale_by_gap
        self._cache: dict[str, tuple[np.ndarray, np.ndarray] | None] = {}

    def has(self, name: str) -> bool:
        return name in self._tables

    def get(self, name: str) -> tuple[np.ndarray, np.ndarray] | None:
        if name not in self._cache:
            table = self._tables.get(name)
            self._cache[name] = (
                None
                if table is None
                else _vector_series(table, name, self._notes, self._stale_by_gap)
            )
        return self._cache[name]


def _acceleration_with_gravity(
    vectors: _Vectors, platform: str, standardised: bool, notes: list[str]
) -> tuple[np.ndarray, np.ndarray] | None:
    """Acceleration including gravity in the Android convention, in m/s^2."""
    ios_sign = platform == "ios" and not standardised
    total = vectors.get("TotalAcceleration") if platform == "android" else None
    if total is not None:
        return total
    user = vectors.get("Accelerometer") if vectors.has("Gravity") else None
    gravity = vectors.get("Gravity") if user is not None else None
    uncalibrated = (
        vectors.get("AccelerometerUncalibrated") if user is None or gravity is None else None
    )
    if user is not None and gravity is not None:
        t_s, xyz = _add_gravity(user, gravity, notes)
        notes.append("accelerometer: Accelerometer.csv (without gravity) + Gravity.csv")
    elif uncalibrated is not None:
        t_s, xyz = uncalibrated
        if platform == "ios" and not standardised:
            xyz = xyz * GRAVITY_MPS2
            notes.append("accelerometer: AccelerometerUncalibrated in g converted to m/s^2")
        else:
            notes.append("accelerometer: AccelerometerUncalibrated (includes gravity)")
    else:
        return None
    if ios_sign:
        # iOS reports the inertial force (gravity -z lying flat); Android the reaction (+z).
        xyz = -xyz
        notes.append("accelerometer: iOS sign convention negated to Android's (+z up lying flat)")
    return t_s, xyz


def _add_gravity(
    user: tuple[np.ndarray, np.ndarray], gravity: tuple[np.ndarray, np.ndarray], notes: list[str]
) -> tuple[np.ndarray, np.ndarray]:
    """User acceleration plus gravity at the user samples' times.

    Both come from the same device-motion update on iOS, so the time stamps normally coincide;
    otherwise gravity (a slowly turning vector) is interpolated, and user samples outside the
    gravity stream's span are dropped.
    """
    t_u, a_u = user
    t_g, a_g = gravity
    inside = (t_u >= t_g[0]) & (t_u <= t_g[-1])
    if not inside.all():
        notes.append(
            f"Accelerometer: dropped {int((~inside).sum())} samples outside Gravity's time span"
        )
        t_u, a_u = t_u[inside], a_u[inside]
    # interpolate on a local origin so that float64 keeps sub-microsecond steps
    t0 = t_g[0]
    g_at = np.column_stack([np.interp(t_u - t0, t_g - t0, a_g[:, k]) for k in range(3)])
    return t_u, a_u + g_at


def _location(
    table: Table, platform: str, notes: list[str], stale_by_gap: bool
) -> dict[str, np.ndarray] | None:
    table.require("time", "latitude", "longitude")
    if table.n_rows == 0:
        notes.append("Location: no fixes")
        return None
    t_s, keep = _times(table, "Location", notes, stale_by_gap)
    lat, lon = table.floats("latitude"), table.floats("longitude")

    def optional(name: str) -> np.ndarray:
        return table.floats(name) if table.has(name) else np.full(table.n_rows, np.nan)

    speed = optional("speed")
    bearing = optional("bearing")
    accuracy = optional("horizontalAccuracy")
    vertical = optional("verticalAccuracy")
    # iOS: a negative horizontal accuracy marks the coordinates themselves as invalid
    invalid = keep & (accuracy < 0)
    # Android writes 0, 0 until the first fix
    no_fix = keep & (lat == 0) & (lon == 0)
    for mask, why in ((invalid, "negative horizontalAccuracy"), (no_fix, "position 0, 0")):
        if mask.any():
            notes.append(f"Location: dropped {int(mask.sum())} fixes with {why} (no position)")
            keep &= ~mask
    # negative values mark "not available" in these
    speed[speed < 0] = np.nan
    bearing[bearing < 0] = np.nan
    vertical[vertical <= 0] = np.nan  # iOS: -1 = altitude invalid; Android: 0 = none reported
    if platform == "android" and table.has("bearingAccuracy"):
        # Android's getBearing() returns 0 when the fix has no bearing; so does its accuracy
        no_bearing = (bearing == 0) & (table.floats("bearingAccuracy") == 0)
        bearing[no_bearing] = np.nan
    if table.has("altitudeAboveMeanSeaLevel"):
        altitude = table.floats("altitudeAboveMeanSeaLevel")
        notes.append("gps.altitude: altitudeAboveMeanSeaLevel (above mean sea level)")
    else:
        altitude = optional("altitude")
        if np.isfinite(altitude).any():
            notes.append("gps.altitude: above the WGS84 ellipsoid (the export has no MSL altitude)")
    keep &= np.isfinite(lat) & np.isfinite(lon)
    keep &= ~_repeated_fixes(table, keep, notes)
    # in the order of gps_stream's arguments
    cols = [c[keep] for c in (lat, lon, speed, bearing, accuracy, altitude, vertical)]
    t_s, cols = sort_unique(t_s[keep], cols, "Location", notes)
    if t_s.size == 0:
        notes.append("Location: no usable fixes")
        return None
    return gps_stream(t_s, *cols)


def _repeated_fixes(table: Table, keep: np.ndarray, notes: list[str]) -> np.ndarray:
    """Mask of kept fixes identical in every value to the kept fix before them.

    Android delivers some fixes several times within milliseconds (a real highway export has
    2,950 of 6,854 rows repeating the previous row's position, speed, bearing and accuracy);
    the first delivery is the fix, the copies would fake a standstill.
    """
    value_cols = [c for c in table.columns if c not in ("time", "seconds_elapsed")]
    rows = list(zip(*(table.columns[c] for c in value_cols), strict=True))
    repeat = np.zeros(len(rows), dtype=bool)
    previous: tuple[str, ...] | None = None
    for i in np.flatnonzero(keep):
        repeat[i] = rows[i] == previous
        previous = rows[i]
    if repeat.any():
        notes.append(
            f"Location: dropped {int(repeat.sum())} fixes repeating the previous fix's values"
        )
    return repeat
