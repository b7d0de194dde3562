"""Parse and validate `roadgrade.trip/v1` documents into `Trip` objects.

Every problem is reported as a `TripError` whose `field` names the offending JSON path
(e.g. ``streams.gyroscope.t``) and whose message says what is wrong. Problems with an
unambiguous repair (time stamps in milliseconds, an accelerometer in g, a gyroscope in deg/s,
exact duplicate samples, a few non-finite samples, a few out-of-order samples) are repaired and
the repair is recorded in `Trip.notes`; anything else rejects the trip.
"""

from __future__ import annotations

import gzip
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from app.geodesy import TrackPlane
from app.trips.model import (
    GRAVITY_MPS2,
    SCHEMA,
    GpsSeries,
    SpeedSeries,
    Trip,
    Vector3Series,
)


class TripError(ValueError):
    """A trip that cannot be used, with the JSON path of the offending field."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


@dataclass(frozen=True)
class TripLimits:
    """Bounds a trip must respect (they protect the service as much as the estimator).

    Attributes
    ----------
    max_samples_per_stream : samples in any one stream (6 h at 400 Hz by default).
    max_decompressed_bytes : size of the JSON document after gzip decompression.
    min_imu_samples, min_imu_duration_s : shortest usable accelerometer/gyroscope stream.
    min_gps_fixes : fewest GNSS fixes.
    max_bad_fraction : largest share of non-finite, duplicated or out-of-order samples that is
        repaired by dropping or sorting; above it the trip is rejected.
    """

    max_samples_per_stream: int = 6 * 3600 * 400
    max_decompressed_bytes: int = 1 << 30
    min_imu_samples: int = 200
    min_imu_duration_s: float = 30.0
    min_gps_fixes: int = 10
    max_bad_fraction: float = 0.05
    max_id_length: int = 128


DEFAULT_LIMITS = TripLimits()

_VECTOR_STREAMS = ("accelerometer", "gyroscope", "magnetometer")
_GPS_OPTIONAL = ("speed", "bearing", "accuracy", "altitude")


def load_trip(path: str | Path, limits: TripLimits = DEFAULT_LIMITS) -> Trip:
    """Read a trip file (``.json`` or gzip-compressed ``.json.gz``) and validate it."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise TripError("file", f"cannot read {p}: {exc.strerror or exc}") from exc
    return parse_trip_bytes(data, limits)


def decompress_gzip(data: bytes, max_bytes: int) -> bytes:
    """Decompress gzip data, refusing output larger than `max_bytes` (gzip bombs)."""
    d = zlib.decompressobj(16 + zlib.MAX_WBITS)
    try:
        out = d.decompress(data, max_bytes + 1)
    except zlib.error as exc:
        raise TripError("body", f"corrupt gzip data: {exc}") from exc
    if len(out) > max_bytes or d.unconsumed_tail:
        raise TripError("body", f"decompressed trip exceeds {max_bytes} bytes")
    if not d.eof:
        raise TripError("body", "truncated gzip data")
    return out


def parse_trip_bytes(data: bytes, limits: TripLimits = DEFAULT_LIMITS) -> Trip:
    """Parse JSON bytes (optionally gzip-compressed, detected by magic number)."""
    if data[:2] == b"\x1f\x8b":
        data = decompress_gzip(data, limits.max_decompressed_bytes)
    elif len(data) > limits.max_decompressed_bytes:
        raise TripError("body", f"trip exceeds {limits.max_decompressed_bytes} bytes")
    try:
        doc = orjson.loads(data)
    except orjson.JSONDecodeError as exc:
        raise TripError("body", f"not valid JSON: {exc}") from exc
    return parse_trip(doc, limits)


def _require_str(
    doc: Mapping[str, Any], key: str, limits: TripLimits, optional: bool
) -> str | None:
    value = doc.get(key)
    if value is None:
        if optional:
            return None
        raise TripError(key, "required field is missing")
    if isinstance(value, (int, float)) and not isinstance(value, bool) and optional:
        value = str(value)
    if not isinstance(value, str):
        raise TripError(key, f"must be a string, got {type(value).__name__}")
    value = value.strip()
    if not value:
        if optional:
            return None
        raise TripError(key, "must not be empty")
    if len(value) > limits.max_id_length:
        raise TripError(key, f"longer than {limits.max_id_length} characters")
    if any(ord(c) < 32 for c in value):
        raise TripError(key, "contains control characters")
    return value


def _array(obj: Mapping[str, Any], key: str, path: str, limits: TripLimits) -> np.ndarray:
    if key not in obj or obj[key] is None:
        raise TripError(f"{path}.{key}", "required array is missing")
    raw = obj[key]
    if isinstance(raw, np.ndarray):  # in-memory documents (simulator, importers)
        if raw.ndim != 1 or raw.size > limits.max_samples_per_stream:
            raise TripError(
                f"{path}.{key}", "must be a flat array of numbers within the size limit"
            )
        try:
            return raw.astype(np.float64)
        except (TypeError, ValueError) as exc:
            raise TripError(f"{path}.{key}", "must be a flat array of numbers") from exc
    if not isinstance(raw, list):
        raise TripError(f"{path}.{key}", f"must be an array of numbers, got {type(raw).__name__}")
    if len(raw) > limits.max_samples_per_stream:
        raise TripError(
            f"{path}.{key}",
            f"{len(raw)} samples exceed the limit of {limits.max_samples_per_stream}",
        )
    try:
        arr = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TripError(f"{path}.{key}", "must be a flat array of numbers") from exc
    if arr.ndim != 1:
        raise TripError(f"{path}.{key}", "must be a flat array of numbers")
    return arr


def _optional_array(
    obj: Mapping[str, Any], key: str, path: str, n: int, limits: TripLimits
) -> np.ndarray:
    if obj.get(key) is None:
        return np.full(n, np.nan)
    arr = _array(obj, key, path, limits)
    if arr.size != n:
        raise TripError(f"{path}.{key}", f"has {arr.size} values but {path}.t has {n}")
    arr = arr.copy()
    arr[~np.isfinite(arr)] = np.nan
    return arr


def _time_unit_fix(t: np.ndarray, path: str, notes: list[str]) -> np.ndarray:
    """Convert ms/us/ns epoch stamps to seconds (unambiguous by magnitude)."""
    med = float(np.nanmedian(np.abs(t))) if t.size else 0.0
    for threshold, factor, unit in (
        (1e17, 1e-9, "nanoseconds"),
        (1e14, 1e-6, "microseconds"),
        (1e11, 1e-3, "milliseconds"),
    ):
        if med > threshold:
            notes.append(f"{path}.t: converted from {unit} to seconds")
            return t * factor
    return t


def _clean_series(
    t: np.ndarray,
    cols: list[np.ndarray],
    required: int,
    path: str,
    notes: list[str],
    limits: TripLimits,
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Drop non-finite rows, sort out-of-order rows, drop duplicated time stamps.

    `required` columns (the first ones of `cols`) must be finite; the rest may hold NaN.
    """
    n = t.size
    if n == 0:
        raise TripError(f"{path}.t", "stream is empty")
    finite = np.isfinite(t)
    for c in cols[:required]:
        finite &= np.isfinite(c)
    n_bad = int(n - finite.sum())
    if n_bad:
        if n_bad > limits.max_bad_fraction * n:
            raise TripError(path, f"{n_bad} of {n} samples hold NaN or infinite values")
        notes.append(f"{path}: dropped {n_bad} samples with NaN or infinite values")
        t = t[finite]
        cols = [c[finite] for c in cols]
    dt = np.diff(t)
    n_back = int((dt < 0).sum())
    if n_back:
        if n_back > limits.max_bad_fraction * t.size:
            raise TripError(
                f"{path}.t", f"time goes backwards at {n_back} places: not a time series"
            )
        order = np.argsort(t, kind="stable")
        t = t[order]
        cols = [c[order] for c in cols]
        notes.append(f"{path}.t: sorted {n_back} out-of-order samples")
        dt = np.diff(t)
    dup = np.concatenate(([False], dt == 0))
    n_dup = int(dup.sum())
    if n_dup:
        if n_dup > limits.max_bad_fraction * t.size:
            raise TripError(f"{path}.t", f"{n_dup} duplicated time stamps")
        keep = ~dup
        t = t[keep]
        cols = [c[keep] for c in cols]
        notes.append(f"{path}.t: dropped {n_dup} samples with duplicated time stamps")
    return t, cols


def _vector_stream(
    streams: Mapping[str, Any], name: str, notes: list[str], limits: TripLimits
) -> Vector3Series | None:
    path = f"streams.{name}"
    obj = streams.get(name)
    if obj is None:
        return None
    if not isinstance(obj, Mapping):
        raise TripError(path, f"must be an object with t, x, y, z arrays, got {type(obj).__name__}")
    t = _array(obj, "t", path, limits)
    xyz = [_array(obj, k, path, limits) for k in ("x", "y", "z")]
    for k, a in zip("xyz", xyz, strict=True):
        if a.size != t.size:
            raise TripError(f"{path}.{k}", f"has {a.size} values but {path}.t has {t.size}")
    t = _time_unit_fix(t, path, notes)
    t, xyz = _clean_series(t, xyz, 3, path, notes, limits)
    return Vector3Series(t_s=t, xyz=np.column_stack(xyz))


def _check_imu_stream(s: Vector3Series, path: str, limits: TripLimits) -> None:
    if len(s) < limits.min_imu_samples:
        raise TripError(
            path, f"only {len(s)} samples; at least {limits.min_imu_samples} are needed"
        )
    dur = float(s.t_s[-1] - s.t_s[0])
    if dur < limits.min_imu_duration_s:
        raise TripError(
            path, f"covers {dur:.1f} s; at least {limits.min_imu_duration_s:.0f} s are needed"
        )


def _gps_stream(streams: Mapping[str, Any], notes: list[str], limits: TripLimits) -> GpsSeries:
    path = "streams.gps"
    obj = streams.get("gps")
    if obj is None:
        raise TripError(path, "required stream is missing")
    if not isinstance(obj, Mapping):
        raise TripError(
            path, f"must be an object with t, lat, lon arrays, got {type(obj).__name__}"
        )
    t = _array(obj, "t", path, limits)
    lat = _array(obj, "lat", path, limits)
    lon = _array(obj, "lon", path, limits)
    for k, a in (("lat", lat), ("lon", lon)):
        if a.size != t.size:
            raise TripError(f"{path}.{k}", f"has {a.size} values but {path}.t has {t.size}")
    opt = [_optional_array(obj, k, path, t.size, limits) for k in _GPS_OPTIONAL]
    t = _time_unit_fix(t, path, notes)
    fin = np.isfinite(lat) & np.isfinite(lon)
    bad = fin & ((np.abs(lat) > 90) | (np.abs(lon) > 180))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise TripError(
            f"{path}.lat", f"coordinate out of range at index {i}: lat={lat[i]}, lon={lon[i]}"
        )
    # (0, 0) is what some loggers write before the first fix.
    zero = fin & (lat == 0) & (lon == 0)
    if zero.any():
        lat = lat.copy()
        lat[zero] = np.nan
        notes.append(f"{path}: dropped {int(zero.sum())} fixes at (0, 0)")
    t, cols = _clean_series(t, [lat, lon, *opt], 2, path, notes, limits)
    lat, lon, speed, bearing, acc, alt = cols
    speed = speed.copy()
    speed[speed < 0] = np.nan  # negative speed marks "invalid" on Android and iOS
    if t.size < limits.min_gps_fixes:
        raise TripError(path, f"only {t.size} fixes; at least {limits.min_gps_fixes} are needed")
    return GpsSeries(t, lat, lon, speed, bearing, acc, alt)


def _obd_stream(
    streams: Mapping[str, Any], notes: list[str], limits: TripLimits
) -> SpeedSeries | None:
    path = "streams.obd_speed"
    obj = streams.get("obd_speed")
    if obj is None:
        return None
    if not isinstance(obj, Mapping):
        raise TripError(
            path, f"must be an object with t and speed arrays, got {type(obj).__name__}"
        )
    t = _array(obj, "t", path, limits)
    v = _array(obj, "speed", path, limits)
    if v.size != t.size:
        raise TripError(f"{path}.speed", f"has {v.size} values but {path}.t has {t.size}")
    t = _time_unit_fix(t, path, notes)
    t, (v,) = _clean_series(t, [v], 1, path, notes, limits)
    if (v < -0.5).any():
        raise TripError(f"{path}.speed", "negative vehicle speed")
    if float(np.max(v, initial=0.0)) > 90.0:
        raise TripError(
            f"{path}.speed",
            f"speed {float(v.max()):.0f} m/s is not a road vehicle's (units must be m/s)",
        )
    if t.size < 10:
        return None
    return SpeedSeries(t, np.clip(v, 0.0, None))


def _still_magnitude(acc: Vector3Series) -> float:
    """Median magnitude over the steadiest tenth of ~1 s windows (the phone at rest or
    cruising), where only gravity remains if it is included."""
    mag = np.linalg.norm(acc.xyz, axis=1)
    win = max(round(acc.rate_hz), 5)
    n_win = mag.size // win
    if n_win < 3:
        return float(np.median(mag))
    blocks = mag[: n_win * win].reshape(n_win, win)
    steady = np.argsort(blocks.std(axis=1))[: max(n_win // 10, 1)]
    return float(np.median(blocks[steady]))


def _fix_accelerometer_units(acc: Vector3Series, notes: list[str]) -> Vector3Series:
    med = _still_magnitude(acc)
    if 0.8 <= med <= 1.25:
        notes.append(
            f"streams.accelerometer: magnitude at rest {med:.3f} looks like g; converted to m/s^2"
        )
        return Vector3Series(acc.t_s, acc.xyz * GRAVITY_MPS2)
    if 8.0 <= med <= 11.8:
        return acc
    if med < 3.0:
        raise TripError(
            "streams.accelerometer",
            f"magnitude at rest {med:.2f} m/s^2: gravity seems to be removed "
            "(the contract wants acceleration including gravity, e.g. Android TYPE_ACCELEROMETER)",
        )
    raise TripError(
        "streams.accelerometer",
        f"magnitude at rest {med:.2f} is neither m/s^2 (~9.81) nor g (~1) with gravity included",
    )


def _gps_turn_rate(gps: GpsSeries) -> tuple[np.ndarray, np.ndarray]:
    """Course-over-ground rate (rad/s) at the midpoints of consecutive moving fixes."""
    x, y = TrackPlane.around(gps.lon_deg, gps.lat_deg).to_xy(gps.lon_deg, gps.lat_deg)
    dx, dy, dt = np.diff(x), np.diff(y), np.diff(gps.t_s)
    step = np.hypot(dx, dy)
    course = np.arctan2(dx, dy)
    ok = (step > 4.0) & (dt > 0) & (dt < 3.0)
    tm = 0.5 * (gps.t_s[1:] + gps.t_s[:-1])
    c, tc = course[ok], tm[ok]
    if c.size < 3:
        return np.empty(0), np.empty(0)
    dc = np.angle(np.exp(1j * np.diff(c)))
    dtc = np.diff(tc)
    good = dtc < 3.0
    return 0.5 * (tc[1:] + tc[:-1])[good], (dc / np.maximum(dtc, 1e-3))[good]


def _fix_gyroscope_units(gyro: Vector3Series, gps: GpsSeries, notes: list[str]) -> Vector3Series:
    """Detect a gyroscope reporting deg/s by comparing it with the GNSS turn rate."""
    mag = np.linalg.norm(gyro.xyz, axis=1)
    t_turn, rate = _gps_turn_rate(gps)
    ratio = np.nan
    if t_turn.size:
        turning = np.abs(rate) > 0.08
        if turning.sum() >= 5:
            # gyro magnitude smoothed over ~1 s around each GNSS turn-rate sample
            csum = np.concatenate(([0.0], np.cumsum(mag)))
            lo = np.searchsorted(gyro.t_s, t_turn[turning] - 0.5)
            hi = np.searchsorted(gyro.t_s, t_turn[turning] + 0.5)
            valid = hi > lo
            if valid.sum() >= 5:
                g = (csum[hi[valid]] - csum[lo[valid]]) / (hi[valid] - lo[valid])
                ratio = float(np.median(g / np.abs(rate[turning][valid])))
    if np.isfinite(ratio):
        if 25.0 <= ratio <= 130.0:
            notes.append(
                f"streams.gyroscope: turn rate is {ratio:.0f}x the GNSS course rate: "
                "deg/s converted to rad/s"
            )
            return Vector3Series(gyro.t_s, np.deg2rad(gyro.xyz))
        if 0.4 <= ratio <= 2.5:
            return gyro
    p99 = float(np.percentile(mag, 99.5))
    if p99 > 8.0:
        # no road vehicle turns at more than a revolution per second for 0.5 % of a trip
        notes.append(
            f"streams.gyroscope: 99.5th percentile rate {p99:.1f} is implausible in rad/s: "
            "deg/s converted to rad/s"
        )
        return Vector3Series(gyro.t_s, np.deg2rad(gyro.xyz))
    return gyro


def parse_trip(doc: Any, limits: TripLimits = DEFAULT_LIMITS) -> Trip:
    """Validate a decoded JSON document and build a `Trip`.

    Raises
    ------
    TripError
        naming the field and what is wrong with it.
    """
    if not isinstance(doc, Mapping):
        raise TripError("body", f"must be a JSON object, got {type(doc).__name__}")
    schema = doc.get("schema")
    if schema != SCHEMA:
        raise TripError("schema", f"must be {SCHEMA!r}, got {schema!r}")
    notes: list[str] = []
    trip_id = _require_str(doc, "trip_id", limits, optional=False)
    device_id = _require_str(doc, "device_id", limits, optional=False)
    vehicle_id = _require_str(doc, "vehicle_id", limits, optional=True)
    phone_model = _require_str(doc, "phone_model", limits, optional=True)
    streams = doc.get("streams")
    if streams is None:
        raise TripError("streams", "required object is missing")
    if not isinstance(streams, Mapping):
        raise TripError("streams", f"must be an object, got {type(streams).__name__}")
    for name in ("accelerometer", "gyroscope"):
        if streams.get(name) is None:
            raise TripError(f"streams.{name}", "required stream is missing")
    acc = _vector_stream(streams, "accelerometer", notes, limits)
    gyro = _vector_stream(streams, "gyroscope", notes, limits)
    mag = _vector_stream(streams, "magnetometer", notes, limits)
    gps = _gps_stream(streams, notes, limits)
    obd = _obd_stream(streams, notes, limits)
    assert acc is not None and gyro is not None
    _check_imu_stream(acc, "streams.accelerometer", limits)
    _check_imu_stream(gyro, "streams.gyroscope", limits)
    # One clock for all streams: each must overlap the IMU's time span.
    t0, t1 = max(acc.t_s[0], gyro.t_s[0]), min(acc.t_s[-1], gyro.t_s[-1])
    if t1 - t0 < limits.min_imu_duration_s:
        raise TripError("streams.gyroscope.t", "accelerometer and gyroscope do not overlap in time")
    for name, s_t in (("gps", gps.t_s), ("obd_speed", obd.t_s if obd is not None else None)):
        if s_t is None:
            continue
        overlap = min(t1, s_t[-1]) - max(t0, s_t[0])
        if overlap < 0.5 * (t1 - t0) and overlap < 60.0:
            raise TripError(
                f"streams.{name}.t",
                f"spans {s_t[0]:.1f}..{s_t[-1]:.1f} s but the IMU spans {t0:.1f}..{t1:.1f} s: "
                "all streams must share one clock",
            )
    acc = _fix_accelerometer_units(acc, notes)
    gyro = _fix_gyroscope_units(gyro, gps, notes)
    return Trip(
        trip_id=str(trip_id),
        device_id=str(device_id),
        vehicle_id=vehicle_id,
        phone_model=phone_model,
        accelerometer=acc,
        gyroscope=gyro,
        magnetometer=mag,
        gps=gps,
        obd_speed=obd,
        notes=tuple(notes),
    )


def read_json_maybe_gzip(path: str | Path) -> Any:
    """Load a JSON (or .json.gz) file that is not a trip, e.g. a GeoJSON road network."""
    p = Path(path)
    raw = p.read_bytes()
    if raw[:2] == b"\x1f\x8b":
        raw = gzip.decompress(raw)
    return orjson.loads(raw)
