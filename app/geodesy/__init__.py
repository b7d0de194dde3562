"""Geodesy: the one place where WGS84 degrees become metres (see `app.geodesy.projection`)."""

from app.geodesy.projection import (
    EARTH_RADIUS_M,
    METRES_PER_DEGREE_EQUATOR,
    GeodesyError,
    LocalProjection,
    TrackPlane,
)

__all__ = [
    "EARTH_RADIUS_M",
    "METRES_PER_DEGREE_EQUATOR",
    "GeodesyError",
    "LocalProjection",
    "TrackPlane",
]
