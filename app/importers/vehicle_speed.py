"""Vehicle speed from logs other than the phone's (OBD-II, CAN), and merging it into a trip.

Such logs have no gyroscope, so they never make a trip alone; their speed joins a phone
recording of the same drive as the contract's optional ``obd_speed`` stream (m/s), which the
estimator prefers to GPS speed.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np

from app.importers.archive import DEFAULT_LIMITS, ArchiveLimits, read_limited, source_label
from app.importers.result import LoggerFormatError
from app.importers.tables import decode_text, parse_csv
from app.importers.timebase import parse_local_times, sort_unique

# m/s per unit
SPEED_UNITS = {
    "mph": 0.44704,
    "km/h": 1.0 / 3.6,
    "kmh": 1.0 / 3.6,
    "kph": 1.0 / 3.6,
    "m/s": 1.0,
    "mps": 1.0,
    "knots": 1852.0 / 3600.0,
}
# Keep vehicle speed this far beyond the phone's IMU span (the estimator interpolates at the
# edges); the rest of a longer log belongs to no part of the trip.
_EDGE_S = 5.0


def speed_to_mps(values: np.ndarray, unit: str) -> np.ndarray:
    """Convert speeds in `unit` (one of `SPEED_UNITS`) to m/s."""
    key = unit.strip().lower()
    if key not in SPEED_UNITS:
        raise LoggerFormatError(f"unknown speed unit {unit!r}; use one of {sorted(SPEED_UNITS)}")
    return np.asarray(values, dtype=np.float64) * SPEED_UNITS[key]


def import_can_speed_csv(
    path: str | Path | bytes,
    column: str = "Speed (MPH)",
    unit: str = "mph",
    *,
    time_column: str = "Time",
    utc_offset_s: float | None = None,
    limits: ArchiveLimits = DEFAULT_LIMITS,
) -> tuple[np.ndarray, np.ndarray]:
    """Vehicle speed from a CAN-bus CSV log (e.g. the BMW log of the Austin drive).

    Parameters
    ----------
    path : the CSV (path or bytes).
    column : the speed column's header.
    unit : its unit: ``"mph"``, ``"km/h"``, ``"m/s"`` or ``"knots"``.
    time_column : the time column: wall-clock text (``2018-04-08 10:31:37.005628``, with or
        without a UTC offset) or UNIX epoch seconds.
    utc_offset_s : local time minus UTC in seconds, required when the times carry no offset;
        `ImportResult.utc_offset_s` of the phone recording of the same drive gives it.

    Returns
    -------
    t_s : (n,) UNIX epoch seconds, strictly increasing.
    speed_mps : (n,) vehicle speed in m/s.
    """
    data = read_limited(path, limits, "vehicle speed CSV")
    label = source_label(path)
    table = parse_csv(decode_text(data, label), label)
    table.require(time_column, column)
    cells = table.columns[time_column]
    numeric = table.floats(time_column) if _looks_numeric(cells) else None
    if numeric is not None:
        t_s = numeric
    else:
        local_s, stated = parse_local_times(cells, f"{label}: {time_column}")
        if np.isfinite(stated).mean() > 0.5:
            t_s = local_s - stated
        elif utc_offset_s is None:
            raise LoggerFormatError(
                f"{label}: column {time_column!r} holds local times without a UTC offset; pass "
                "utc_offset_s (e.g. the utc_offset_s of the phone recording of the same drive)"
            )
        else:
            t_s = local_s - utc_offset_s
    speed = speed_to_mps(table.floats(column), unit)
    ok = np.isfinite(t_s) & np.isfinite(speed)
    t_s, (speed,) = sort_unique(t_s[ok], [speed[ok]], label, [])
    _check_speed(speed, label, column)
    return t_s, speed


def _looks_numeric(cells: list[str]) -> bool:
    sample = [c.strip() for c in cells[:20] if c.strip()]
    try:
        [float(c) for c in sample]
    except ValueError:
        return False
    return bool(sample)


def _check_speed(speed_mps: np.ndarray, label: str, column: str) -> None:
    if speed_mps.size == 0:
        raise LoggerFormatError(f"{label}: column {column!r} holds no speed values")
    if (speed_mps < -0.5).any():
        raise LoggerFormatError(f"{label}: column {column!r} holds negative speeds")
    top = float(speed_mps.max())
    if top > 90.0:
        raise LoggerFormatError(
            f"{label}: column {column!r} reaches {top:.0f} m/s after conversion; check the unit"
        )


def merge_obd_speed(trip: dict[str, Any], t_s: np.ndarray, speed_mps: np.ndarray) -> dict[str, Any]:
    """A copy of `trip` with vehicle speed as its ``obd_speed`` stream.

    Samples more than a few seconds outside the phone's IMU span are left out (a longer log
    covers more than this trip); a log that does not overlap the recording at all is refused,
    because then the two were not made on the same drive or not on the same clock. An existing
    ``obd_speed`` stream is replaced.

    Parameters
    ----------
    trip : a ``roadgrade.trip/v1`` document (as returned by an importer).
    t_s : (n,) epoch seconds of the speed samples, on the trip's clock.
    speed_mps : (n,) vehicle speed in m/s.
    """
    t_s = np.asarray(t_s, dtype=np.float64)
    speed_mps = np.asarray(speed_mps, dtype=np.float64)
    if t_s.shape != speed_mps.shape or t_s.ndim != 1:
        raise LoggerFormatError("vehicle speed: t_s and speed_mps must be 1-D of equal length")
    streams = trip.get("streams")
    if not isinstance(streams, dict) or "accelerometer" not in streams:
        raise LoggerFormatError("merge_obd_speed needs a trip document with an accelerometer")
    imu_t = np.asarray(streams["accelerometer"]["t"], dtype=np.float64)
    t0, t1 = float(imu_t[0]), float(imu_t[-1])
    ok = np.isfinite(t_s) & np.isfinite(speed_mps)
    t_s, (speed_mps,) = sort_unique(t_s[ok], [speed_mps[ok]], "vehicle speed", [])
    _check_speed(speed_mps, "vehicle speed", "speed_mps")
    inside = (t_s >= t0 - _EDGE_S) & (t_s <= t1 + _EDGE_S)
    if not inside.any():
        raise LoggerFormatError(
            f"vehicle speed spans {t_s[0]:.1f}..{t_s[-1]:.1f} s but the phone recording spans "
            f"{t0:.1f}..{t1:.1f} s: not the same drive, or the clocks differ (time zone?)"
        )
    merged = copy.copy(trip)
    merged["streams"] = dict(streams)
    merged["streams"]["obd_speed"] = {
        "t": t_s[inside],
        "speed": np.clip(speed_mps[inside], 0, None),
    }
    return merged
