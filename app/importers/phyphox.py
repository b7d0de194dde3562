"""phyphox (RWTH Aachen) CSV export: a zip of one CSV per export set, or a single CSV.

Facts this reader relies on (phyphox exports and source, no phyphox file is among the real
test data):

- Headers are quoted, English by default: ``"Time (s)","Acceleration x (m/s^2)",...``,
  ``"Gyroscope x (rad/s)"``, ``"Magnetic field x (µT)"``, location ``"Latitude (°)"``,
  ``"Longitude (°)"``, ``"Altitude (m)"`` (older: ``"Height (m)"``), ``"Speed (m/s)"`` (older:
  ``"Velocity (m/s)"``), ``"Direction (°)"``, ``"Horizontal Accuracy (m)"``,
  ``"Vertical Accuracy (m)"``; the "Pressure" sensor ``"Time (s)","Pressure (hPa)"``. Three
  dialects: comma, tab, and semicolon with decimal commas.
- ``"Linear Acceleration x (m/s^2)"`` ("Acceleration without g") has gravity removed; the
  contract needs "Acceleration with g".
- ``Time (s)`` counts from the experiment's start; ``meta/time.csv`` maps it to the clock
  (rows ``"START"``/``"PAUSE"`` with ``experiment time`` and ``system time`` in epoch seconds).
  Pausing stops the experiment clock while the wall clock runs on, so each stretch is mapped
  from its own START row.
- On iOS phyphox multiplies CoreMotion's acceleration by -9.81 (ExperimentSensorInput.swift,
  ``kG = -9.81``) and keeps rotation rates as they are, so both platforms already follow the
  Android convention; nothing is negated here.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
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
from app.importers.timebase import sort_unique

# experiment seconds -> epoch seconds
ToEpoch = Callable[[np.ndarray], np.ndarray]
# a trip document's stream: name -> values
Stream = dict[str, np.ndarray]

_TIME = re.compile(r"^time \(s\)(?: #\d+)?$", re.I)
_VECTORS = {
    "accelerometer": re.compile(r"^acceleration ([xyz]) \(m/s(?:\^2|²)\)$", re.I),
    "linear": re.compile(r"^linear acceleration ([xyz]) \(m/s(?:\^2|²)\)$", re.I),
    "gyroscope": re.compile(r"^gyroscope ([xyz]) \(rad/s\)$", re.I),
    "magnetometer": re.compile(r"^magnetic field ([xyz]) \((?:µ|μ|u)t\)$", re.I),
}
_LOCATION = {
    "lat": re.compile(r"^latitude \(°\)$", re.I),
    "lon": re.compile(r"^longitude \(°\)$", re.I),
    "altitude": re.compile(r"^(?:altitude|height) \(m\)$", re.I),
    "speed": re.compile(r"^(?:speed|velocity) \(m/s\)$", re.I),
    "bearing": re.compile(r"^direction \(°\)$", re.I),
    "accuracy": re.compile(r"^horizontal accuracy \(m\)$", re.I),
    "vertical_accuracy": re.compile(r"^vertical accuracy \(m\)$", re.I),
}
_PRESSURE = re.compile(r"^pressure \((hpa|kpa|pa|mbar)\)$", re.I)
# hPa per unit of the pressure column
_PRESSURE_FACTORS = {"hpa": 1.0, "mbar": 1.0, "kpa": 10.0, "pa": 0.01}


@dataclass
class _Csv:
    table: Table
    decimal_comma: bool

    def floats(self, column: str) -> np.ndarray:
        return self.table.floats(column, decimal_comma=self.decimal_comma)


def _parse(text: str, name: str, notes: list[str]) -> _Csv:
    first = text.split("\n", 1)[0]
    if "\t" in first:
        delimiter, comma = "\t", False
    elif first.count(";") > first.count(","):
        delimiter, comma = ";", True
    else:
        delimiter, comma = ",", False
    table = parse_csv(text, name, delimiter=delimiter, notes=notes, number_repeated_names=True)
    return _Csv(table, comma)


def _time_column_for(header: list[str], index: int) -> str | None:
    """The nearest ``Time (s)`` column left of `index` (each buffer's time precedes it)."""
    for name in reversed(header[:index]):
        if _TIME.match(name):
            return name
    return None


def import_phyphox(
    source: str | Path | bytes,
    *,
    trip_id: str | None = None,
    device_id: str | None = None,
    start_epoch_s: float | None = None,
    limits: ArchiveLimits = DEFAULT_LIMITS,
) -> ImportResult:
    """Convert a phyphox CSV export (zip or single CSV) to a ``roadgrade.trip/v1`` document.

    Parameters
    ----------
    source : path or bytes of the zip (``CSV (Comma, decimal point)`` and the other CSV
        formats) or of one CSV.
    trip_id : defaults to an id derived from the content.
    device_id : defaults to a hash of the device model in ``meta/device.csv``.
    start_epoch_s : UNIX time of the experiment's start; needed only without
        ``meta/time.csv`` (a bare CSV only counts seconds from the start).
    limits : size and compression bounds.
    """
    notes: list[str] = []
    csvs: dict[str, _Csv] = {}
    meta_time: _Csv | None = None
    meta_device: _Csv | None = None
    if is_archive(source):
        files = open_export(source, limits)
        notes.extend(files.notes)
        source_format = "phyphox-zip"
        for name in sorted(files.names):
            if not name.lower().endswith(".csv"):
                continue
            lower = name.lower()
            if lower.endswith("meta/time.csv"):
                meta_time = _parse(decode_text(files.read(name), name), name, notes)
            elif lower.endswith("meta/device.csv"):
                meta_device = _parse(decode_text(files.read(name), name), name, notes)
            # other CSVs are read beyond their first line only if it names sensor columns
            elif is_phyphox_header(files.peek(name, 1024).decode("utf-8", errors="replace")):
                csvs[name] = _parse(decode_text(files.read(name), name), name, notes)
        digest = files.digest()
    else:
        data = read_limited(source, limits, "phyphox CSV")
        name = source_label(source)
        csvs[name] = _parse(decode_text(data, name), name, notes)
        source_format = "phyphox-csv"
        digest = file_digest(data)
    if not csvs:
        raise LoggerFormatError(
            "no phyphox data CSV (a header with 'Time (s)' and sensor columns) in the export"
        )
    to_epoch = _clock(meta_time, start_epoch_s, notes)
    streams = _streams(csvs, to_epoch, notes)
    require_streams(
        streams,
        {
            "accelerometer": "no 'Acceleration x (m/s^2)' columns (export 'Acceleration with g'"
            "; 'Linear Acceleration' lacks gravity)",
            "gyroscope": "no 'Gyroscope x (rad/s)' columns",
            "gps": "no 'Latitude (°)' / 'Longitude (°)' columns",
        },
    )
    model = _device_model(meta_device)
    return ImportResult(
        trip=build_trip(
            trip_id=trip_id or content_trip_id(source_format, digest),
            device_id=choose_device_id(
                device_id, recorded_id=None, device_name=model, digest=digest, notes=notes
            ),
            phone_model=model,
            streams=streams,
        ),
        notes=notes,
        source_format=source_format,
    )


def is_phyphox_header(head: str) -> bool:
    """Whether the first line of `head` is a phyphox header (a time and a sensor column)."""
    first = head.split("\n", 1)[0]
    cells = [c.strip().strip('"') for c in re.split(r"[,;\t]", first)]
    patterns = [*_VECTORS.values(), _LOCATION["lat"], _PRESSURE]
    return any(_TIME.match(c) for c in cells) and any(p.match(c) for c in cells for p in patterns)


def _clock(meta_time: _Csv | None, start_epoch_s: float | None, notes: list[str]) -> ToEpoch:
    """A function mapping experiment seconds to epoch seconds."""
    if meta_time is not None:
        table = meta_time.table
        table.require("event", "experiment time", "system time")
        events = [e.strip().upper() for e in table.columns["event"]]
        exp_s = meta_time.floats("experiment time")
        sys_s = meta_time.floats("system time")
        starts = np.array([e == "START" for e in events]) & np.isfinite(exp_s) & np.isfinite(sys_s)
        if starts.any():
            order = np.argsort(exp_s[starts], kind="stable")
            exp0, sys0 = exp_s[starts][order], sys_s[starts][order]
            if starts.sum() > 1:
                notes.append(f"phyphox: {int(starts.sum())} START events (the run was paused)")

            def to_epoch(t: np.ndarray) -> np.ndarray:
                i = np.clip(np.searchsorted(exp0, t, side="right") - 1, 0, exp0.size - 1)
                return sys0[i] + (t - exp0[i])

            return to_epoch
        notes.append("phyphox: meta/time.csv has no START event")
    if start_epoch_s is None:
        raise LoggerFormatError(
            "phyphox: without meta/time.csv the times only count seconds from the experiment's "
            "start; export the zip (it holds meta/time.csv) or pass start_epoch_s"
        )
    start = float(start_epoch_s)

    def shifted(t: np.ndarray) -> np.ndarray:
        return t + start

    return shifted


def _timed_rows(
    csv: _Csv,
    time_col: str,
    required: list[np.ndarray],
    optional: list[np.ndarray],
    to_epoch: ToEpoch,
    label: str,
    notes: list[str],
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Epoch times and columns of the rows whose time and `required` values are all finite
    (`optional` ones may be NaN), sorted, one per time stamp."""
    t = csv.floats(time_col)
    ok = np.isfinite(t)
    for c in required:
        ok &= np.isfinite(c)
    return sort_unique(to_epoch(t[ok]), [c[ok] for c in (*required, *optional)], label, notes)


def _streams(
    csvs: dict[str, _Csv], to_epoch: ToEpoch, notes: list[str]
) -> dict[str, dict[str, np.ndarray]]:
    streams: dict[str, dict[str, np.ndarray]] = {}
    for name, csv in csvs.items():
        header = list(csv.table.columns)
        for stream, pattern in _VECTORS.items():
            axes = {m.group(1).lower(): h for h in header if (m := pattern.match(h))}
            if set(axes) != {"x", "y", "z"}:
                continue
            if stream == "linear":
                if "accelerometer" not in streams:
                    notes.append(f"{name}: linear acceleration (without g) is not used")
                continue
            if stream in streams:
                notes.append(f"{name}: a second {stream} table is ignored")
                continue
            time_col = _time_column_for(header, header.index(axes["x"]))
            if time_col is None:
                continue
            values = [csv.floats(axes[a]) for a in "xyz"]
            t_s, values = _timed_rows(
                csv, time_col, values, [], to_epoch, f"{name} {stream}", notes
            )
            if t_s.size:
                streams[stream] = vector_stream(t_s, np.column_stack(values))
        if "gps" not in streams and (gps := _location(csv, name, to_epoch, notes)):
            streams["gps"] = gps
        if "barometer" not in streams and (baro := _pressure(csv, name, to_epoch, notes)):
            streams["barometer"] = baro
    return streams


def _location(csv: _Csv, name: str, to_epoch: ToEpoch, notes: list[str]) -> Stream | None:
    """The ``gps`` stream of a CSV with latitude and longitude columns."""
    header = list(csv.table.columns)
    cols = {k: next((h for h in header if p.match(h)), None) for k, p in _LOCATION.items()}
    lat_col, lon_col = cols["lat"], cols["lon"]
    if lat_col is None or lon_col is None:
        return None
    time_col = _time_column_for(header, header.index(lat_col))
    if time_col is None:
        return None
    n = csv.table.n_rows
    # in the order of gps_stream's arguments
    keys = ("speed", "bearing", "accuracy", "altitude", "vertical_accuracy")
    extra = {k: csv.floats(c) if (c := cols[k]) is not None else np.full(n, np.nan) for k in keys}
    for k in ("speed", "bearing", "accuracy", "vertical_accuracy"):
        extra[k][extra[k] < 0] = np.nan
    lat_lon = [csv.floats(lat_col), csv.floats(lon_col)]
    optional = [extra[k] for k in keys]
    t_s, arrays = _timed_rows(csv, time_col, lat_lon, optional, to_epoch, f"{name} gps", notes)
    return gps_stream(t_s, *arrays) if t_s.size else None


def _pressure(csv: _Csv, name: str, to_epoch: ToEpoch, notes: list[str]) -> Stream | None:
    """The optional ``barometer`` stream (hPa) of a CSV with a ``Pressure (hPa)`` column; a
    column that cannot be read leaves the trip without it (noted), never fails the import."""
    header = list(csv.table.columns)
    found = next(((h, m) for h in header if (m := _PRESSURE.match(h))), None)
    if found is None:
        return None
    column, match = found
    time_col = _time_column_for(header, header.index(column))
    if time_col is None:
        return None
    try:
        pressure = csv.floats(column) * _PRESSURE_FACTORS[match.group(1).lower()]
        label = f"{name} pressure"
        t_s, (pressure,) = _timed_rows(csv, time_col, [pressure], [], to_epoch, label, notes)
    except LoggerFormatError as exc:
        notes.append(left_out_note(exc, "barometer"))
        return None
    return {"t": t_s, "pressure": pressure} if t_s.size else None


def _device_model(meta_device: _Csv | None) -> str | None:
    if meta_device is None or not meta_device.table.has("property", "value"):
        return None
    props = dict(
        zip(meta_device.table.columns["property"], meta_device.table.columns["value"], strict=True)
    )
    model = " ".join(p for p in (props.get("deviceBrand", ""), props.get("deviceModel", "")) if p)
    return model.strip() or None
