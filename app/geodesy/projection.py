"""Metric planes around a point: WGS84 degrees to metres and back.

Two planes, each for what it is good at:

- `LocalProjection`: transverse Mercator on the WGS84 ellipsoid (pyproj), with scale factor 1
  on its central meridian. Its point scale factor is about ``1 + x**2 / (2 R**2)`` at an
  east-west distance ``x`` from the centre (R ~ 6,378 km), so lengths measured in the plane are
  too long by less than 1e-5 within 28 km east or west of the centre (5e-6 at 20 km) and by no
  measurable amount north-south. Road networks (segment lengths, positions along segments,
  the spatial index) and the simulator's world (roads, terrain, DEM cells) live in it.
- `TrackPlane`: an equirectangular plane on a sphere of radius `EARTH_RADIUS_M` around a GNSS
  track's median position. It is a few multiplications, so it suits per-fix work where only
  short baselines matter: speed and course from consecutive fixes, the kinematic plausibility
  checks, the distances between a trip's own positions in the per-trip elevation fit. Over a
  city-sized track its distances are off by a few parts in 1e4 (the sphere, and the
  convergence of meridians away from the median latitude), far below GNSS noise.

Why the sphere's radius is 6,371,000 m (the mean radius, IUGG's 6,371,008.8 m rounded): it is
the radius every track computation of the core has always used, and the evaluation's figures
depend on it to the last digit. `METRES_PER_DEGREE_EQUATOR` is the other, separate number the
simulator has always sized its DEM's 1 arc-second cells with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

EARTH_RADIUS_M = 6_371_000.0  # sphere of `TrackPlane`
# The equator's degree of longitude (WGS84: 111,319.5 m), rounded as the simulator has always
# used it for the width of a DEM cell of `res` degrees: res * this * cos(latitude).
METRES_PER_DEGREE_EQUATOR = 111_320.0


class GeodesyError(ValueError):
    """A projection centre outside the valid range of longitudes and latitudes."""


class LocalProjection:
    """Transverse Mercator (k = 1, WGS84) centred on (``lon0_deg``, ``lat0_deg``).

    Parameters
    ----------
    lon0_deg, lat0_deg : float
        Centre of the plane in WGS84 degrees; it maps to (0, 0) m.

    Raises
    ------
    GeodesyError
        A centre longitude outside [-180, 180] or latitude outside (-90, 90).
    """

    def __init__(self, lon0_deg: float, lat0_deg: float) -> None:
        lon0 = float(lon0_deg)
        lat0 = float(lat0_deg)
        if not (np.isfinite(lon0) and -180.0 <= lon0 <= 180.0):
            raise GeodesyError(f"projection centre longitude {lon0_deg!r} is not in [-180, 180]")
        if not (np.isfinite(lat0) and -90.0 < lat0 < 90.0):
            raise GeodesyError(f"projection centre latitude {lat0_deg!r} is not in (-90, 90)")
        # pyproj takes a few tenths of a second to import; TrackPlane (parsing an upload, the
        # plausibility checks) needs only numpy
        import pyproj

        self.lon0_deg = lon0
        self.lat0_deg = lat0
        self.crs = pyproj.CRS.from_proj4(
            f"+proj=tmerc +lat_0={lat0!r} +lon_0={lon0!r} +k=1 +x_0=0 +y_0=0 "
            "+ellps=WGS84 +units=m +no_defs"
        )
        self._forward = pyproj.Transformer.from_crs("EPSG:4326", self.crs, always_xy=True)
        self._inverse = pyproj.Transformer.from_crs(self.crs, "EPSG:4326", always_xy=True)
        self._proj = pyproj.Proj(self.crs)

    def __repr__(self) -> str:
        return f"LocalProjection(lon0_deg={self.lon0_deg!r}, lat0_deg={self.lat0_deg!r})"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LocalProjection):
            return NotImplemented
        return self.lon0_deg == other.lon0_deg and self.lat0_deg == other.lat0_deg

    def __hash__(self) -> int:
        return hash((self.lon0_deg, self.lat0_deg))

    def to_xy(self, lon_deg: ArrayLike, lat_deg: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """WGS84 degrees to plane metres.

        Parameters
        ----------
        lon_deg, lat_deg : array_like, same shape
            Longitude and latitude in degrees.

        Returns
        -------
        x_m, y_m : np.ndarray, float64, same shape
            East and north in metres from the centre.
        """
        lon = np.asarray(lon_deg, dtype=np.float64)
        lat = np.asarray(lat_deg, dtype=np.float64)
        x, y = self._forward.transform(lon, lat)
        return np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)

    def to_lonlat(self, x_m: ArrayLike, y_m: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Plane metres to WGS84 degrees (inverse of `to_xy`).

        Parameters
        ----------
        x_m, y_m : array_like, same shape
            East and north in metres from the centre.

        Returns
        -------
        lon_deg, lat_deg : np.ndarray, float64, same shape
        """
        x = np.asarray(x_m, dtype=np.float64)
        y = np.asarray(y_m, dtype=np.float64)
        lon, lat = self._inverse.transform(x, y)
        return np.asarray(lon, dtype=np.float64), np.asarray(lat, dtype=np.float64)

    def convergence_deg(self, lon_deg: ArrayLike, lat_deg: ArrayLike) -> np.ndarray:
        """Meridian convergence: true azimuth = grid azimuth + this, in degrees.

        Grid north and true north differ by about ``dlon * sin(lat)`` away from the central
        meridian (0.07 deg at 0.1 deg of longitude in Monaco), enough to matter for headings.

        Parameters
        ----------
        lon_deg, lat_deg : array_like, same shape
            Where to evaluate it, WGS84 degrees.

        Returns
        -------
        np.ndarray, float64, same shape, degrees
        """
        lon = np.asarray(lon_deg, dtype=np.float64)
        lat = np.asarray(lat_deg, dtype=np.float64)
        if lon.size == 0:
            return np.zeros(lon.shape)
        factors = self._proj.get_factors(lon, lat)
        return np.asarray(factors.meridian_convergence, dtype=np.float64).reshape(lon.shape)


@dataclass(frozen=True)
class TrackPlane:
    """Equirectangular plane on a sphere of `EARTH_RADIUS_M`, true to scale at `lat0_deg`:

        x = R (lon - lon0) cos(lat0),  y = R (lat - lat0)   (angles in radians)

    Parameters
    ----------
    lon0_deg, lat0_deg : float
        Centre of the plane (maps to (0, 0) m), WGS84 degrees.
    """

    lon0_deg: float
    lat0_deg: float

    @classmethod
    def around(cls, lon_deg: ArrayLike, lat_deg: ArrayLike) -> TrackPlane:
        """The plane centred on a track's median longitude and latitude (NaNs ignored)."""
        lon = np.asarray(lon_deg, dtype=np.float64)
        lat = np.asarray(lat_deg, dtype=np.float64)
        return cls(float(np.nanmedian(lon)), float(np.nanmedian(lat)))

    def to_xy(self, lon_deg: ArrayLike, lat_deg: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """WGS84 degrees (array_like, same shape) to east and north metres from the centre."""
        lon = np.asarray(lon_deg, dtype=np.float64)
        lat = np.asarray(lat_deg, dtype=np.float64)
        x = np.radians(lon - self.lon0_deg) * np.cos(np.radians(self.lat0_deg)) * EARTH_RADIUS_M
        y = np.radians(lat - self.lat0_deg) * EARTH_RADIUS_M
        return x, y
