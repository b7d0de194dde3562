"""Parse and validate `roadgrade.trip/v1` documents into `Trip` objects.

Every problem is reported as a `TripError` whose `field` names the offending JSON path
(e.g. ``streams.gyroscope.t``) and whose message says what is wrong. Problems with an
unambiguous repair (time stamps in milliseconds, an accelerometer in g, a gyroscope in deg/s,
exact duplicate samples, a few non-finite samples, a few out-of-order samples) are repaired and
the repair is recorded in `Trip.notes`; anything else rejects the trip.

The barometer is the exception: an optional stream that the trip is usable without, it never
rejects the trip. Its problems are repaired and noted like the others' where the repair is
unambiguous (Pa or kPa for hPa, a few bad samples, isolated spikes, a stretch where the sensor
froze); anything else drops the stream, and the note names its field and the problem exactly as
the error would have. An optional ``gps.vertical_accuracy`` that cannot be read is ignored the
same way.
"""

from __future__ import annotations

import gzip
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from app.geodesy import TrackPlane
from app.trips.document import NumberArray, loads_document
from app.trips.files import (  # the numpy-free part (app.trips.files), re-exported here
    DEFAULT_LIMITS,
    TripError,
    TripLimits,
    decompress_gzip,
    read_trip_file,
)
from app.trips.model import (
    GRAVITY_MPS2,
    SCHEMA,
    BarometerSeries,
    GpsSeries,
    SpeedSeries,
    Trip,
    Vector3Series,
)

_VECTOR_STREAMS = ("accelerometer", "gyroscope", "magnetometer")
_GPS_OPTIONAL = ("speed", "bearing", "accuracy", "altitude")
# Plausible static pressure: above the highest road (~5,800 m, ~500 hPa) with margin, below the
# deepest depression (Dead Sea, ~1,065 hPa) with margin.
PRESSURE_RANGE_HPA = (300.0, 1100.0)
# (lowest, highest median, factor to hPa, unit) of the units a barometer is reported in
_PRESSURE_UNITS = (
    (30_000.0, 110_000.0, 0.01, "Pa"),
    (30.0, 110.0, 10.0, "kPa"),
)
# Running median window (samples) of the spike test: spikes of up to 4 samples stand out.
_SPIKE_WINDOW = 9
# A spike departs from the running median by this many robust standard deviations (or by
# `TripLimits.barometer_spike_hpa`, whichever is larger).
_SPIKE_SIGMAS = 8.0
# A stuck stretch holds at least this many samples (two readings a minute apart that happen to
# agree, around a gap, are no dead sensor).
_STUCK_MIN_SAMPLES = 10
_BAROMETER_DROPPED = "the optional barometer stream is dropped (the trip is used without it)"


def load_trip(path: str | Path, limits: TripLimits = DEFAULT_LIMITS) -> Trip:
    """Read a trip file (``.json`` or gzip-compressed ``.json.gz``) and validate it."""
    return parse_trip_bytes(read_trip_file(path, limits), limits)


def parse_trip_bytes(data: bytes, limits: TripLimits = DEFAULT_LIMITS) -> Trip:
    """Parse JSON bytes (optionally gzip-compressed, detected by magic number)."""
    if data[:2] == b"\x1f\x8b":
        data = decompress_gzip(data, limits.max_decompressed_bytes)
    elif len(data) > limits.max_decompressed_bytes:
        raise TripError("body", f"trip exceeds {limits.max_decompressed_bytes} bytes")
    try:
        doc = loads_document(data)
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
    if isinstance(raw, NumberArray):  # read straight into numpy (app.trips.document)
        if len(raw) > limits.max_samples_per_stream:
            raise TripError(
                f"{path}.{key}",
                f"{len(raw)} samples exceed the limit of {limits.max_samples_per_stream}",
            )
        return raw.values
    if isinstance(raw, np.ndarray):  # in-memory documents (simulator, importers)
        if raw.ndim != 1 or raw.size > limits.max_samples_per_stream:
            raise TripError(
                f"{path}.{key}", "must be a flat array of numbers within the size limit"
            )
        try:
            return raw.astype(np.float64)
        except (TypeError, ValueError, OverflowError) as exc:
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
    except (TypeError, ValueError, OverflowError) as exc:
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
    magnitude = np.abs(t[np.isfinite(t)])
    for threshold, factor, unit in (
        (1e17, 1e-9, "nanoseconds"),
        (1e14, 1e-6, "microseconds"),
        (1e11, 1e-3, "milliseconds"),
    ):
        if _median_exceeds(magnitude, threshold):
            notes.append(f"{path}.t: converted from {unit} to seconds")
            return t * factor
    return t


def _median_exceeds(x: np.ndarray, threshold: float) -> bool:
    """median(x) > threshold (False for no x), by counting: the median itself (a partial
    sort of the whole stream) only when half of x exactly is above the threshold."""
    if x.size == 0:
        return False
    above = int(np.count_nonzero(x > threshold))
    if 2 * above > x.size + 1:
        return True  # both middle values (or the middle one) are above
    if 2 * above < x.size:
        return False  # the middle one(s) are not: at most a half minus one above
    return float(np.median(x)) > threshold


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


def _read_stream(
    streams: Mapping[str, Any],
    name: str,
    keys: tuple[str, ...],
    notes: list[str],
    limits: TripLimits,
) -> tuple[np.ndarray, list[np.ndarray]] | None:
    """Read stream `name` = ``{t, <keys>}``, all arrays required and of one length: times in
    seconds, cleaned by `_clean_series`. None when the stream is absent."""
    path = f"streams.{name}"
    obj = streams.get(name)
    if obj is None:
        return None
    if not isinstance(obj, Mapping):
        arrays = (" and " if len(keys) == 1 else ", ").join(("t", *keys))
        raise TripError(path, f"must be an object with {arrays} arrays, got {type(obj).__name__}")
    t = _array(obj, "t", path, limits)
    cols = [_array(obj, k, path, limits) for k in keys]
    for k, a in zip(keys, cols, strict=True):
        if a.size != t.size:
            raise TripError(f"{path}.{k}", f"has {a.size} values but {path}.t has {t.size}")
    t = _time_unit_fix(t, path, notes)
    return _clean_series(t, cols, len(keys), path, notes, limits)


def _vector_stream(
    streams: Mapping[str, Any], name: str, notes: list[str], limits: TripLimits
) -> Vector3Series | None:
    got = _read_stream(streams, name, ("x", "y", "z"), notes, limits)
    if got is None:
        return None
    t, xyz = got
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
    try:
        vacc = _optional_array(obj, "vertical_accuracy", path, t.size, limits)
    except TripError as exc:
        # added to the contract later than the others: a client's mistake in it costs the
        # trip nothing but the altitude weights
        notes.append(f"{exc}; ignored (optional)")
        vacc = np.full(t.size, np.nan)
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
    t, cols = _clean_series(t, [lat, lon, *opt, vacc], 2, path, notes, limits)
    lat, lon, speed, bearing, acc, alt, vacc = cols
    speed = speed.copy()
    speed[speed < 0] = np.nan  # negative speed marks "invalid" on Android and iOS
    vacc = vacc.copy()
    vacc[vacc <= 0] = np.nan  # iOS: negative = altitude invalid; Android: 0 = not reported
    if t.size < limits.min_gps_fixes:
        raise TripError(path, f"only {t.size} fixes; at least {limits.min_gps_fixes} are needed")
    return GpsSeries(t, lat, lon, speed, bearing, acc, alt, vacc)


def _obd_stream(
    streams: Mapping[str, Any], notes: list[str], limits: TripLimits
) -> SpeedSeries | None:
    path = "streams.obd_speed"
    got = _read_stream(streams, "obd_speed", ("speed",), notes, limits)
    if got is None:
        return None
    t, (v,) = got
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


def _barometer_stream(
    streams: Mapping[str, Any],
    gps: GpsSeries,
    imu_span_s: tuple[float, float],
    notes: list[str],
    limits: TripLimits,
) -> BarometerSeries | None:
    """The optional barometer, repaired where that is unambiguous; None (with a note naming the
    field and the problem) where it is absent or unusable. Never raises for its content."""
    own: list[str] = []
    try:
        got = _read_stream(streams, "barometer", ("pressure",), own, limits)
        if got is None:
            return None
        t, (p,) = got
        series = _checked_barometer(t, p, gps, imu_span_s, own, limits)
    except TripError as exc:
        # the repairs made before the stream proved unusable concern nothing the trip keeps
        notes.append(f"{exc}; {_BAROMETER_DROPPED}")
        return None
    notes.extend(own)
    return series


def _checked_barometer(
    t: np.ndarray,
    p: np.ndarray,
    gps: GpsSeries,
    imu_span_s: tuple[float, float],
    notes: list[str],
    limits: TripLimits,
) -> BarometerSeries:
    """The barometer's values in hPa without bad samples, or a TripError saying why it is of
    no use (`t`, `p`: the stream as `_read_stream` cleaned it)."""
    path = "streams.barometer"
    p = _pressure_units(p, f"{path}.pressure", notes)
    t, p = _drop_out_of_range(t, p, f"{path}.pressure", notes, limits)
    t, p = _drop_spikes(t, p, f"{path}.pressure", notes, limits)
    t, p = _drop_stuck(t, p, gps, f"{path}.pressure", notes, limits)
    if t.size < limits.min_barometer_samples:
        raise TripError(
            path, f"only {t.size} samples; at least {limits.min_barometer_samples} are needed"
        )
    span = float(t[-1] - t[0])
    if span < limits.min_barometer_duration_s:
        raise TripError(
            path,
            f"covers {span:.1f} s; at least {limits.min_barometer_duration_s:.0f} s are needed",
        )
    _check_one_clock("barometer", t, imu_span_s)
    return BarometerSeries(t, p)


def _pressure_units(p: np.ndarray, path: str, notes: list[str]) -> np.ndarray:
    """Pressure in hPa: Pa and kPa told apart by magnitude (their ranges do not overlap)."""
    n_zero = int((p == 0).sum())
    if 2 * n_zero >= p.size:
        raise TripError(path, f"{n_zero} of {p.size} values are 0: the phone measured nothing")
    med = float(np.median(p))
    lo, hi = PRESSURE_RANGE_HPA
    if lo <= med <= hi:
        return p
    for unit_lo, unit_hi, factor, unit in _PRESSURE_UNITS:
        if unit_lo <= med <= unit_hi:
            notes.append(f"{path}: median {med:.6g} looks like {unit}; converted to hPa")
            return p * factor
    raise TripError(
        path,
        f"median {med:.6g} is no air pressure in hPa ({lo:.0f}-{hi:.0f}), kPa or Pa",
    )


def _drop_samples(
    t: np.ndarray,
    p: np.ndarray,
    bad: np.ndarray,
    what: str,
    path: str,
    notes: list[str],
    limits: TripLimits,
) -> tuple[np.ndarray, np.ndarray]:
    """Drop the `bad` samples when they are few (noted), else give up on the stream."""
    n_bad = int(bad.sum())
    if not n_bad:
        return t, p
    if n_bad > limits.max_bad_fraction * p.size:
        raise TripError(path, f"{n_bad} of {p.size} samples {what}: too many to repair")
    notes.append(f"{path}: dropped {n_bad} samples {what}")
    return t[~bad], p[~bad]


def _drop_out_of_range(
    t: np.ndarray, p: np.ndarray, path: str, notes: list[str], limits: TripLimits
) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = PRESSURE_RANGE_HPA
    bad = (p < lo) | (p > hi)
    return _drop_samples(t, p, bad, f"outside {lo:.0f}-{hi:.0f} hPa", path, notes, limits)


def _drop_spikes(
    t: np.ndarray, p: np.ndarray, path: str, notes: list[str], limits: TripLimits
) -> tuple[np.ndarray, np.ndarray]:
    """Isolated spikes: samples far from the running median of their neighbours.

    A running median follows ramps and steps (a climb, a window opened) exactly, so only
    short excursions stand out. The scale is the residuals' median absolute deviation, floored
    by `TripLimits.barometer_spike_hpa` so that a quantised, nearly constant signal (MAD 0) does
    not make every quantum step a spike.
    """
    if p.size < _SPIKE_WINDOW:
        return t, p
    resid = p - running_median(p, _SPIKE_WINDOW)
    sigma = 1.4826 * float(np.median(np.abs(resid)))
    thresh = max(_SPIKE_SIGMAS * sigma, limits.barometer_spike_hpa)
    bad = np.abs(resid) > thresh
    what = f"more than {thresh:.2f} hPa off the running median of {_SPIKE_WINDOW} (spikes)"
    return _drop_samples(t, p, bad, what, path, notes, limits)


def running_median(x: np.ndarray, size: int) -> np.ndarray:
    """Median over the `size` samples centred on each (the ends repeated beyond the stream):
    ``scipy.ndimage.median_filter(x, size, mode="nearest")`` for 1-D x and odd `size`, without
    importing scipy.ndimage (a fifth of a second) into every trip parse."""
    half = size // 2
    padded = np.pad(x, (half, size - 1 - half), mode="edge")
    return np.median(np.lib.stride_tricks.sliding_window_view(padded, size), axis=1)


def _distance_covered_m(gps: GpsSeries, t0: float, t1: float) -> float:
    """How far the vehicle got between t0 and t1 by its GNSS track: the integrated speed (0
    where the fixes have none) or the farthest fix from the first (on the `TrackPlane` around
    the first fix), whichever is larger; position jitter at a standstill adds little to
    either."""
    i, j = np.searchsorted(gps.t_s, [t0, t1])
    t = np.concatenate(([t0], gps.t_s[i:j], [t1]))
    v = np.interp(t, gps.t_s, np.nan_to_num(gps.speed_mps))
    travelled = float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t)))
    if j - i < 2:
        return travelled
    lon, lat = gps.lon_deg[i:j], gps.lat_deg[i:j]
    x, y = TrackPlane(float(lon[0]), float(lat[0])).to_xy(lon, lat)
    farthest = float(np.hypot(x, y).max())
    return max(travelled, farthest)


def _drop_stuck(
    t: np.ndarray,
    p: np.ndarray,
    gps: GpsSeries,
    path: str,
    notes: list[str],
    limits: TripLimits,
) -> tuple[np.ndarray, np.ndarray]:
    """A sensor that stopped measuring: exactly one value for `barometer_stuck_s` or longer
    while the vehicle covered `barometer_stuck_moved_m` (a real barometer's noise and the
    road's height change move the reading well within that). Those samples are dropped; the
    stream, when they are most of it."""
    if p.size < 2:
        return t, p
    # runs of equal consecutive values: [starts[k], ends[k]] inclusive
    change = np.flatnonzero(np.diff(p) != 0)
    starts = np.concatenate(([0], change + 1))
    ends = np.concatenate((change, [p.size - 1]))
    long = (t[ends] - t[starts] >= limits.barometer_stuck_s) & (
        ends - starts + 1 >= _STUCK_MIN_SAMPLES
    )
    stuck = np.zeros(p.size, dtype=bool)
    worst: tuple[float, float, float] | None = None  # (duration, moved, value)
    for a, b in zip(starts[long], ends[long], strict=True):
        moved = _distance_covered_m(gps, float(t[a]), float(t[b]))
        if moved < limits.barometer_stuck_moved_m:
            continue
        stuck[a : b + 1] = True
        duration = float(t[b] - t[a])
        if worst is None or duration > worst[0]:
            worst = (duration, moved, float(p[a]))
    if worst is None:
        return t, p
    duration, moved, value = worst
    why = (
        f"stuck at {value:.6g} hPa for {duration:.0f} s while the vehicle moved "
        f"{moved / 1000:.1f} km: the sensor stopped measuring"
    )
    if 2 * int(stuck.sum()) >= p.size:
        raise TripError(path, why)
    notes.append(f"{path}: dropped {int(stuck.sum())} samples, {why}")
    return t[~stuck], p[~stuck]


def _norm_rows(xyz: np.ndarray) -> np.ndarray:
    """|v| of every row of (n, 3): what np.linalg.norm(axis=1) sums, in the same order, by
    columns (three times faster than its reduction over a short axis)."""
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    return np.sqrt(x * x + y * y + z * z)


def _still_magnitude(acc: Vector3Series) -> float:
    """Median magnitude over the steadiest tenth of ~1 s windows (the phone at rest or
    cruising), where only gravity remains if it is included."""
    mag = _norm_rows(acc.xyz)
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
    mag = _norm_rows(gyro.xyz)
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
        if s_t is not None:
            _check_one_clock(name, s_t, (t0, t1))
    baro = _barometer_stream(streams, gps, (t0, t1), notes, limits)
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
        barometer=baro,
        notes=tuple(notes),
    )


def _check_one_clock(name: str, s_t: np.ndarray, imu_span_s: tuple[float, float]) -> None:
    """Raise unless stream `name` (times `s_t`) overlaps the IMU's span enough to share its
    clock: half the IMU span or a minute."""
    t0, t1 = imu_span_s
    overlap = min(t1, s_t[-1]) - max(t0, s_t[0])
    if overlap < 0.5 * (t1 - t0) and overlap < 60.0:
        raise TripError(
            f"streams.{name}.t",
            f"spans {s_t[0]:.1f}..{s_t[-1]:.1f} s but the IMU spans {t0:.1f}..{t1:.1f} s: "
            "all streams must share one clock",
        )


def read_json_maybe_gzip(path: str | Path) -> Any:
    """Load a JSON (or .json.gz) file that is not a trip, e.g. a GeoJSON road network."""
    p = Path(path)
    raw = p.read_bytes()
    if raw[:2] == b"\x1f\x8b":
        raw = gzip.decompress(raw)
    return orjson.loads(raw)
