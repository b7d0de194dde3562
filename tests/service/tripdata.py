"""Small valid `roadgrade.trip/v1` documents for the API and store tests (not for accuracy:
the end-to-end tests use the simulator's fleet)."""

from __future__ import annotations

import gzip
from typing import Any

import numpy as np
import orjson


def trip_doc(
    trip_id: str = "trip-1",
    device_id: str = "phone-1",
    *,
    seconds: float = 40.0,
    rate_hz: float = 50.0,
    seed: int = 0,
    lon0: float = 7.42,
    lat0: float = 43.73,
) -> dict[str, Any]:
    """A phone lying flat in a car driving north at 10 m/s: gravity on z, GPS at 1 Hz."""
    rng = np.random.default_rng(seed)
    t0 = 1_700_000_000.0
    t = t0 + np.arange(0.0, seconds, 1.0 / rate_hz)
    n = t.size
    acc = np.column_stack(
        [rng.normal(0, 0.05, n), rng.normal(0, 0.05, n), 9.81 + rng.normal(0, 0.05, n)]
    )
    gyro = rng.normal(0, 0.002, (n, 3))
    tg = t0 + np.arange(0.0, seconds, 1.0)
    north_m = 10.0 * (tg - t0)
    lat = lat0 + north_m / 111_195.0
    return {
        "schema": "roadgrade.trip/v1",
        "trip_id": trip_id,
        "device_id": device_id,
        "phone_model": "test",
        "streams": {
            "accelerometer": {"t": t, "x": acc[:, 0], "y": acc[:, 1], "z": acc[:, 2]},
            "gyroscope": {"t": t, "x": gyro[:, 0], "y": gyro[:, 1], "z": gyro[:, 2]},
            "gps": {
                "t": tg,
                "lat": lat,
                "lon": np.full(tg.size, lon0),
                "speed": np.full(tg.size, 10.0),
                "accuracy": np.full(tg.size, 4.0),
            },
        },
    }


def trip_bytes(doc: dict[str, Any], *, compress: bool = False) -> bytes:
    raw = orjson.dumps(doc, default=_contiguous, option=orjson.OPT_SERIALIZE_NUMPY)
    return gzip.compress(raw, mtime=0) if compress else raw


def _contiguous(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(type(obj).__name__)
