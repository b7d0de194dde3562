"""The `roadgrade.trip/v1` trip format: typed arrays, parsing with validation, writing.

See docs/contract.md, section 1.
"""

from app.trips.model import BarometerSeries, GpsSeries, SpeedSeries, Trip, Vector3Series
from app.trips.parse import TripError, load_trip, parse_trip, parse_trip_bytes
from app.trips.write import trip_to_bytes, trip_to_dict, write_trip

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
