"""Torque Pro (Android OBD-II app) ``trackLog.csv``.

Facts this reader relies on (checked on a real 44-minute log in ../shared/data):

- Header names carry leading blanks (``" Device Time"``); ``-`` marks a missing value.
- ``Device Time`` is the phone's wall clock without a zone, millisecond resolution
  (``23-Feb-2022 06:34:27.403``); ``GPS Time`` is a Java date with its zone and whole seconds
  (``Wed Feb 23 06:37:13 GMT+08:00 2022``), ``-`` until the first fix. The zone of GPS Time
  gives Device Time's UTC offset (on the real log Device Time runs 0.37 s ahead of GPS Time).
- OBD speed is ``Speed (OBD)(km/h)`` (the unit in the last parentheses follows the app's unit
  setting); GPS speed ``GPS Speed (Meters/second)``. On the real log OBD speed in m/s and GPS
  speed agree to 0.38 m/s (median).
- The phone's accelerometer is logged (``G(x)``...) but no gyroscope, so a Torque log is a
  vehicle-speed source to merge into a phone recording, not a trip of its own.
"""

from __future__ import annotations

import calendar
import re
from datetime import datetime
from pathlib import Path
from typing import NoReturn

import numpy as np

from app.importers.archive import DEFAULT_LIMITS, ArchiveLimits, read_limited, source_label
from app.importers.result import LoggerFormatError
from app.importers.tables import Table, decode_text, parse_csv
from app.importers.timebase import round_utc_offset_s, sort_unique
from app.importers.vehicle_speed import SPEED_UNITS, speed_to_mps

DEVICE_TIME = "Device Time"
GPS_TIME = "GPS Time"
OBD_SPEED_PREFIX = "Speed (OBD)("

_MONTHS = {m: i for i, m in enumerate(calendar.month_abbr) if m}
# Java Date.toString(): "EEE MMM dd HH:mm:ss zzz yyyy"
_JAVA_DATE = re.compile(
    r"^\w{3} (\w{3}) +(\d{1,2}) (\d{2}):(\d{2}):(\d{2}) "
    r"(?:GMT|UTC)(?:([+-]\d{2}):?(\d{2}))? (\d{4})$"
)


def _java_date_epoch_s(cell: str) -> float:
    """Epoch seconds of a Java date string with a GMT offset zone; NaN when not one."""
    m = _JAVA_DATE.match(cell.strip())
    if m is None:
        return float("nan")
    mon, day, hh, mm, ss, off_h, off_m, year = m.groups()
    if mon not in _MONTHS:
        return float("nan")
    local = calendar.timegm((int(year), _MONTHS[mon], int(day), int(hh), int(mm), int(ss)))
    offset = 0
    if off_h is not None:
        sign = -1 if off_h.startswith("-") else 1
        offset = int(off_h) * 3600 + sign * int(off_m) * 60
    return float(local - offset)


def _device_time_s(cells: list[str]) -> np.ndarray:
    """Device Time read as if it were UTC (NaN where absent)."""
    out = np.full(len(cells), np.nan)
    for i, cell in enumerate(cells):
        s = cell.strip()
        if not s or s == "-":
            continue
        try:
            d = datetime.strptime(s, "%d-%b-%Y %H:%M:%S.%f")
        except ValueError:
            continue
        out[i] = calendar.timegm(d.timetuple()) + d.microsecond * 1e-6
    return out


def _read(
    path: str | Path | bytes, limits: ArchiveLimits, utc_offset_s: float | None
) -> tuple[Table, np.ndarray, list[str]]:
    """The log's table and each row's epoch time (from Device Time), with notes."""
    data = read_limited(path, limits, "Torque log")
    label = source_label(path)
    notes: list[str] = []
    # Torque appends a fresh header when logging restarts into the same file
    table = parse_csv(decode_text(data, label), label, notes=notes, skip_repeated_header=True)
    if not table.has(DEVICE_TIME) and not table.has(GPS_TIME):
        raise LoggerFormatError(
            f"{label}: no {DEVICE_TIME!r} or {GPS_TIME!r} column; not a Torque Pro trackLog.csv"
        )
    gps_s = (
        np.array([_java_date_epoch_s(c) for c in table.columns[GPS_TIME]])
        if table.has(GPS_TIME)
        else np.full(table.n_rows, np.nan)
    )
    if not table.has(DEVICE_TIME):
        notes.append(f"{label}: no {DEVICE_TIME} column; whole-second GPS Time used")
        return table, gps_s, notes
    local_s = _device_time_s(table.columns[DEVICE_TIME])
    if utc_offset_s is None:
        both = np.isfinite(local_s) & np.isfinite(gps_s)
        if not both.any():
            raise LoggerFormatError(
                f"{label}: {DEVICE_TIME} has no time zone and no row has a GPS Time to infer it "
                "from; pass utc_offset_s"
            )
        utc_offset_s = round_utc_offset_s(float(np.median(local_s[both] - gps_s[both])))
        notes.append(
            f"{label}: {DEVICE_TIME} is local time, UTC{utc_offset_s / 3600:+.2f} h (from GPS Time)"
        )
    return table, local_s - utc_offset_s, notes


def _speed_column(table: Table, column: str | None) -> tuple[str, str]:
    if column is not None:
        table.require(column)
        name = column
    else:
        found = [c for c in table.columns if c.startswith(OBD_SPEED_PREFIX)]
        if not found:
            raise LoggerFormatError(
                f"{table.name}: no {OBD_SPEED_PREFIX}...) column: OBD speed was not logged "
                "(add the Speed (OBD) PID to Torque's logged PIDs)"
            )
        name = found[0]
    unit = name.rsplit("(", 1)[-1].rstrip(")") if name.endswith(")") else "km/h"
    if unit.lower() not in SPEED_UNITS:
        raise LoggerFormatError(f"{table.name}: speed column {name!r} has unknown unit {unit!r}")
    return name, unit


def obd_speed_from_torque(
    path: str | Path | bytes,
    *,
    column: str | None = None,
    utc_offset_s: float | None = None,
    limits: ArchiveLimits = DEFAULT_LIMITS,
) -> tuple[np.ndarray, np.ndarray]:
    """OBD-II vehicle speed from a Torque Pro ``trackLog.csv``.

    Parameters
    ----------
    path : the log (path or bytes).
    column : the speed column; default the ``Speed (OBD)(<unit>)`` column, unit from its name.
    utc_offset_s : Device Time minus UTC in seconds; inferred from GPS Time when omitted.

    Returns
    -------
    t_s : (n,) UNIX epoch seconds (phone clock), strictly increasing.
    speed_mps : (n,) vehicle speed in m/s.
    """
    table, t_s, _ = _read(path, limits, utc_offset_s)
    name, unit = _speed_column(table, column)
    speed = speed_to_mps(table.floats(name), unit)
    ok = np.isfinite(t_s) & np.isfinite(speed)
    t_s, (speed,) = sort_unique(t_s[ok], [speed[ok]], table.name, [])
    if t_s.size == 0:
        raise LoggerFormatError(f"{table.name}: column {name!r} holds no speed values")
    return t_s, speed


def import_torque(
    path: str | Path | bytes,
    *,
    trip_id: str | None = None,
    device_id: str | None = None,
    limits: ArchiveLimits = DEFAULT_LIMITS,
) -> NoReturn:
    """Refuse a Torque Pro log as a trip of its own, saying what it holds and what to do.

    The log is read and checked first (so a damaged file reports its own problem), then a
    `LoggerFormatError` explains that the gyroscope is missing and how to use the log's OBD
    speed with a phone recording (`obd_speed_from_torque` and `merge_obd_speed`). `trip_id` and
    `device_id` are accepted for a uniform importer signature.
    """
    del trip_id, device_id
    table, t_s, _ = _read(path, limits, None)
    held = []
    if any(c.startswith(OBD_SPEED_PREFIX) for c in table.columns):
        name = _speed_column(table, None)[0]
        n_speed = int(np.isfinite(table.floats(name)).sum())
        held.append(f"{n_speed} OBD speed samples")
    if table.has("Latitude"):
        held.append(f"{int(np.isfinite(table.floats('Latitude')).sum())} GPS fixes")
    span_min = float(np.nanmax(t_s) - np.nanmin(t_s)) / 60.0 if np.isfinite(t_s).any() else 0.0
    holds = ", ".join(held) or "no OBD speed"
    raise LoggerFormatError(
        f"no gyroscope: Torque Pro's {table.name} ({holds} over {span_min:.0f} min) logs OBD-II "
        "PIDs, GPS and the accelerometer but no gyroscope (the estimator needs accelerometer, "
        "gyroscope and GPS); record the drive with a phone logger too and add this log's speed "
        "with obd_speed_from_torque() and merge_obd_speed()"
    )
