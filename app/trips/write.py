"""Write trips in the `roadgrade.trip/v1` format (JSON, optionally gzip-compressed)."""

from __future__ import annotations

import gzip
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from app.trips.model import SCHEMA, Trip, Vector3Series


def _vec(s: Vector3Series) -> dict[str, Any]:
    # orjson serialises C-contiguous arrays only; a column of the (n, 3) array is strided
    x, y, z = (np.ascontiguousarray(s.xyz[:, k]) for k in range(3))
    return {"t": s.t_s, "x": x, "y": y, "z": z}


def _nan_to_none(a: np.ndarray) -> Any:
    if np.isfinite(a).all():
        return a
    return [None if not np.isfinite(v) else float(v) for v in a]


def trip_to_dict(trip: Trip) -> dict[str, Any]:
    """The contract's JSON document for a `Trip` (numpy arrays left as arrays)."""
    gps = trip.gps
    g: dict[str, Any] = {"t": gps.t_s, "lat": gps.lat_deg, "lon": gps.lon_deg}
    for key, arr in (
        ("speed", gps.speed_mps),
        ("bearing", gps.bearing_deg),
        ("accuracy", gps.accuracy_m),
        ("altitude", gps.altitude_m),
        ("vertical_accuracy", gps.vertical_accuracy_m),
    ):
        if np.isfinite(arr).any():
            g[key] = _nan_to_none(arr)
    streams: dict[str, Any] = {
        "accelerometer": _vec(trip.accelerometer),
        "gyroscope": _vec(trip.gyroscope),
        "gps": g,
    }
    if trip.magnetometer is not None:
        streams["magnetometer"] = _vec(trip.magnetometer)
    if trip.obd_speed is not None:
        streams["obd_speed"] = {"t": trip.obd_speed.t_s, "speed": trip.obd_speed.speed_mps}
    if trip.barometer is not None:
        streams["barometer"] = {"t": trip.barometer.t_s, "pressure": trip.barometer.pressure_hpa}
    doc: dict[str, Any] = {"schema": SCHEMA, "trip_id": trip.trip_id, "device_id": trip.device_id}
    if trip.vehicle_id:
        doc["vehicle_id"] = trip.vehicle_id
    if trip.phone_model:
        doc["phone_model"] = trip.phone_model
    doc["streams"] = streams
    return doc


def trip_to_bytes(doc: dict[str, Any] | Trip, compress: bool = False) -> bytes:
    """Serialise a trip document (numpy arrays allowed) to JSON bytes, gzip if asked."""
    if isinstance(doc, Trip):
        doc = trip_to_dict(doc)
    raw = orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY)
    return gzip.compress(raw, compresslevel=6, mtime=0) if compress else raw


def write_trip(doc: dict[str, Any] | Trip, path: str | Path) -> Path:
    """Write a trip file; gzip-compressed when the name ends in ``.gz``."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(trip_to_bytes(doc, compress=p.suffix == ".gz"))
    return p
