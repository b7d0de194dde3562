"""The `roadgrade.trip/v1` trip format: typed arrays, parsing with validation, writing.

See docs/contract.md, section 1.

The names below are imported on first use (PEP 562), so that importing a light module of this
package (`app.trips.files`, `app.trips.reader`) does not import numpy: the trip reader process
is forked before it (app.entry).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from app.trips.model import BarometerSeries, GpsSeries, SpeedSeries, Trip, Vector3Series
    from app.trips.parse import TripError, load_trip, parse_trip, parse_trip_bytes
    from app.trips.write import trip_to_bytes, trip_to_dict, write_trip

_HOME = {
    "BarometerSeries": "app.trips.model",
    "GpsSeries": "app.trips.model",
    "SpeedSeries": "app.trips.model",
    "Trip": "app.trips.model",
    "Vector3Series": "app.trips.model",
    "TripError": "app.trips.files",
    "load_trip": "app.trips.parse",
    "parse_trip": "app.trips.parse",
    "parse_trip_bytes": "app.trips.parse",
    "trip_to_bytes": "app.trips.write",
    "trip_to_dict": "app.trips.write",
    "write_trip": "app.trips.write",
}

__all__ = [
    "BarometerSeries",
    "GpsSeries",
    "SpeedSeries",
    "Trip",
    "TripError",
    "Vector3Series",
    "load_trip",
    "parse_trip",
    "parse_trip_bytes",
    "trip_to_bytes",
    "trip_to_dict",
    "write_trip",
]


def __getattr__(name: str) -> Any:
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_HOME))
