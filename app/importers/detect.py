"""Tell which logger wrote a file, and import it with the matching reader."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import orjson

from app.importers.archive import (
    DEFAULT_LIMITS,
    ArchiveLimits,
    head_bytes,
    is_archive,
    open_export,
    read_limited,
)
from app.importers.phyphox import import_phyphox, is_phyphox_header
from app.importers.result import ImportResult, LoggerFormatError
from app.importers.sensorlog import LOGGING_TIME, import_sensorlog
from app.importers.sensorlogger import SENSOR_FILES, import_sensorlogger
from app.importers.sensorlogger_push import assemble_sensorlogger_push
from app.importers.torque import DEVICE_TIME, GPS_TIME, import_torque

_SENSORLOGGER_NAMES = {f"{s}.csv".lower() for s in SENSOR_FILES}
# sniffing reads at most this much of each of at most this many archive members
_PEEK_BYTES = 1024
_PEEK_MEMBERS = 64
_SINGLE_SENSORLOGGER_CSV = re.compile(r"^\ufeff?time,seconds_elapsed,")


def detect_format(path: str | Path | bytes, limits: ArchiveLimits = DEFAULT_LIMITS) -> str:
    """Name the export's format, e.g. ``"sensorlogger-zip"`` or ``"torque-csv"``.

    Formats: ``sensorlogger-zip``, ``sensorlogger-csv-dir``, ``sensorlogger-json``,
    ``sensorlogger-push`` (captured HTTP Push bodies: a JSON array or one per line),
    ``sensorlog-csv``, ``sensorlog-zip``, ``phyphox-zip``, ``phyphox-csv``, ``torque-csv``.

    Raises
    ------
    LoggerFormatError
        when the file matches none of them (the message says what was seen).
    """
    if is_archive(path):
        return _detect_archive(path, limits)
    head = head_bytes(path, 4096)
    text = head.decode("utf-8", errors="replace").lstrip("\ufeff").lstrip()
    if text[:1] in ("[", "{"):
        if '"schema"' in text and "roadgrade.trip/" in text:
            raise LoggerFormatError("already a roadgrade.trip document; no import needed")
        if '"sessionId"' in text or '"messageId"' in text:
            return "sensorlogger-push"
        if '"sensor"' in text:
            return "sensorlogger-json"
        raise LoggerFormatError(f"JSON that no importer knows: starts {text[:60]!r}")
    first = text.split("\n", 1)[0]
    header = {c.strip().strip('"') for c in re.split(r"[,;\t]", first)}
    if LOGGING_TIME in header:
        return "sensorlog-csv"
    if DEVICE_TIME in header or GPS_TIME in header:
        return "torque-csv"
    if is_phyphox_header(first):
        return "phyphox-csv"
    if _SINGLE_SENSORLOGGER_CSV.match(first):
        raise LoggerFormatError(
            "a single Sensor Logger CSV: import the whole export (the zip, the folder of CSVs "
            "or the JSON export), which holds accelerometer, gyroscope and location together"
        )
    if head[:2] == b"\x1f\x8b":
        raise LoggerFormatError("a gzip-compressed file: decompress it first")
    shown = repr(first[:80]) if first.isprintable() else f"with bytes {head[:8].hex()}"
    raise LoggerFormatError(f"unrecognized file: no known logger writes a file starting {shown}")


def _detect_archive(path: str | Path | bytes, limits: ArchiveLimits) -> str:
    files = open_export(path, limits)
    if any(n.lower().endswith("meta/time.csv") for n in files.names):
        return "phyphox-zip"
    csvs = [n for n in files.names if n.lower().endswith(".csv")][:_PEEK_MEMBERS]
    for name in csvs:
        first = files.peek(name, _PEEK_BYTES).decode("utf-8", errors="replace").split("\n", 1)[0]
        # phyphox names its files Accelerometer.csv etc. too: the header tells them apart
        if name.rsplit("/", 1)[-1].lower() in _SENSORLOGGER_NAMES and first.startswith(
            ("time,", "version,")
        ):
            return "sensorlogger-zip" if files.is_zip else "sensorlogger-csv-dir"
        if LOGGING_TIME in first:
            return "sensorlog-zip"
        if is_phyphox_header(first):
            return "phyphox-zip"
    listed = ", ".join(sorted(files.names)[:8]) or "no files"
    raise LoggerFormatError(f"{files.label}: no known logger export ({listed})")


def load_push_messages(path: str | Path | bytes, limits: ArchiveLimits) -> list[Any]:
    """Captured push bodies: a JSON array of messages, one message, or one message per line."""
    data = read_limited(path, limits, "push capture")
    try:
        doc = orjson.loads(data)
    except orjson.JSONDecodeError:
        lines = [ln for ln in data.splitlines() if ln.strip()]
        try:
            return [orjson.loads(ln) for ln in lines]
        except orjson.JSONDecodeError as exc:
            raise LoggerFormatError(f"push capture: not JSON nor JSON lines ({exc})") from exc
    return doc if isinstance(doc, list) else [doc]


def import_file(
    path: str | Path | bytes,
    *,
    trip_id: str | None = None,
    device_id: str | None = None,
    limits: ArchiveLimits = DEFAULT_LIMITS,
) -> ImportResult:
    """Detect the format (`detect_format`) and import with the matching reader.

    Raises
    ------
    LoggerFormatError
        for unknown formats, and for formats that cannot make a trip alone (Torque Pro logs
        have no gyroscope; the message says how to merge their speed instead).
    """
    fmt = detect_format(path, limits)
    if fmt.startswith("sensorlogger-push"):
        return assemble_sensorlogger_push(
            load_push_messages(path, limits), trip_id=trip_id, device_id=device_id
        )
    if fmt.startswith("sensorlogger"):
        return import_sensorlogger(path, trip_id=trip_id, device_id=device_id, limits=limits)
    if fmt.startswith("sensorlog"):
        return import_sensorlog(path, trip_id=trip_id, device_id=device_id, limits=limits)
    if fmt.startswith("phyphox"):
        return import_phyphox(path, trip_id=trip_id, device_id=device_id, limits=limits)
    import_torque(path, trip_id=trip_id, device_id=device_id, limits=limits)
