"""What every importer returns, the error it raises, and how it builds the trip document.

The document is the contract's ``roadgrade.trip/v1`` JSON object (CONTRACT.md section 1) with
numpy arrays as values; ``app.trips.trip_to_bytes`` serialises it and ``app.trips.parse_trip``
validates it once it has been decoded from JSON.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.trips.model import SCHEMA

REQUIRED_STREAMS = ("accelerometer", "gyroscope", "gps")


class LoggerFormatError(ValueError):
    """A logger export that cannot be converted; the message says what is wrong or missing."""


@dataclass
class ImportResult:
    """A converted recording.

    Attributes
    ----------
    trip : the ``roadgrade.trip/v1`` document; stream values are float64 numpy arrays.
    notes : what was dropped or converted on the way (for the user who uploaded the file).
    source_format : which reader produced it, e.g. ``"sensorlogger-zip"``.
    utc_offset_s : offset of the logger's local clock from UTC in seconds (local = UTC + offset)
        when the source implied one (SensorLog's ``loggingTime``, Torque's ``GPS Time``), so that
        another log of the same drive written in naive local time can be put on the same clock;
        None when the source only carries UTC time stamps.
    """

    trip: dict[str, Any]
    notes: list[str] = field(default_factory=list)
    source_format: str = ""
    utc_offset_s: float | None = None


def vector_stream(t_s: np.ndarray, xyz: np.ndarray) -> dict[str, np.ndarray]:
    """A ``{t, x, y, z}`` stream from (n,) times in seconds and (n, 3) values."""
    return {
        "t": np.asarray(t_s, dtype=np.float64),
        "x": np.ascontiguousarray(xyz[:, 0], dtype=np.float64),
        "y": np.ascontiguousarray(xyz[:, 1], dtype=np.float64),
        "z": np.ascontiguousarray(xyz[:, 2], dtype=np.float64),
    }


def gps_stream(
    t_s: np.ndarray,
    lat_deg: np.ndarray,
    lon_deg: np.ndarray,
    speed_mps: np.ndarray | None = None,
    bearing_deg: np.ndarray | None = None,
    accuracy_m: np.ndarray | None = None,
    altitude_m: np.ndarray | None = None,
    vertical_accuracy_m: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """A ``gps`` stream; optional columns that hold no finite value are left out.

    The columns' order is the contract's, so that an importer holding them in a list in that
    order can pass them on as ``gps_stream(t_s, *columns)``.
    """
    out: dict[str, np.ndarray] = {
        "t": np.asarray(t_s, dtype=np.float64),
        "lat": np.asarray(lat_deg, dtype=np.float64),
        "lon": np.asarray(lon_deg, dtype=np.float64),
    }
    for key, arr in (
        ("speed", speed_mps),
        ("bearing", bearing_deg),
        ("accuracy", accuracy_m),
        ("altitude", altitude_m),
        ("vertical_accuracy", vertical_accuracy_m),
    ):
        if arr is not None and np.isfinite(arr).any():
            out[key] = np.asarray(arr, dtype=np.float64)
    return out


def left_out_note(exc: Exception, stream: str) -> str:
    """The note for an optional stream (the barometer) whose data could not be read: what was
    wrong with it, and that the trip goes on without it."""
    return f"{exc}; the optional {stream} stream is left out"


def require_streams(streams: Mapping[str, Any], where: Mapping[str, str]) -> None:
    """Raise unless accelerometer, gyroscope and GPS are all present.

    Parameters
    ----------
    streams : the streams found so far.
    where : for each required stream, the source it would have come from (a file or column
        name), so that the message can say what the export lacks.
    """
    missing = [name for name in REQUIRED_STREAMS if name not in streams]
    if not missing:
        return
    label = {"accelerometer": "accelerometer", "gyroscope": "gyroscope", "gps": "GPS"}
    what = " and ".join(label[m] for m in missing)
    why = "; ".join(where[m] for m in missing if m in where)
    raise LoggerFormatError(
        f"no {what}: {why} (the estimator needs accelerometer, gyroscope and GPS)"
    )


def build_trip(
    *,
    trip_id: str,
    device_id: str,
    streams: dict[str, dict[str, np.ndarray]],
    phone_model: str | None = None,
    vehicle_id: str | None = None,
) -> dict[str, Any]:
    """Assemble the ``roadgrade.trip/v1`` document."""
    doc: dict[str, Any] = {"schema": SCHEMA, "trip_id": trip_id, "device_id": device_id}
    if vehicle_id:
        doc["vehicle_id"] = vehicle_id
    if phone_model:
        doc["phone_model"] = phone_model
    doc["streams"] = streams
    return doc


def content_trip_id(source_format: str, digest: str) -> str:
    """A trip id that is the same every time the same content is imported.

    The prefix names the logger, not the container (``sensorlogger-zip`` and
    ``sensorlogger-csv-dir`` both give ``sensorlogger-...``), so that a zip and the folder it
    was extracted to are one trip, not two.
    """
    return f"{source_format.split('-', 1)[0]}-{digest[:24]}"


def name_device_id(name: str) -> str:
    """A pseudonymous device id derived from a device name (not reversible to the name)."""
    return "name-" + hashlib.sha256(name.strip().encode("utf-8")).hexdigest()[:16]


def choose_device_id(
    explicit: str | None,
    *,
    recorded_id: str | None,
    device_name: str | None,
    digest: str,
    notes: list[str],
) -> str:
    """The caller's id, else the logger's own device id, else a hash of the device name.

    With none of those, every import becomes its own device (derived from the content digest),
    which keeps distinct phones apart at the cost of never pooling one phone's trips.
    """
    if explicit:
        return explicit
    if recorded_id and recorded_id.strip():
        return recorded_id.strip()
    if device_name and device_name.strip():
        notes.append(
            f"device_id derived from the device name {device_name.strip()!r}; other phones of "
            "the same name share it, pass device_id to keep them apart"
        )
        return name_device_id(device_name)
    notes.append(
        "the export names no device: device_id derived from the file content, so this trip "
        "counts as its own device; pass device_id to group a phone's trips"
    )
    return "anon-" + digest[:16]
