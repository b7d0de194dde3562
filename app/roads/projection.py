"""A metric plane around a centre point, for lengths, headings and spatial indexing.

The plane is a transverse Mercator projection on the WGS84 ellipsoid with scale factor 1 on its
central meridian. Its point scale factor is about ``1 + x**2 / (2 R**2)`` at an east-west distance
``x`` from the centre (R ~ 6,378 km), so lengths measured in the plane are too long by less than
1e-5 within 28 km east or west of the centre (5e-6 at 20 km) and by no measurable amount
north-south. A city network centred on its bounding box stays well inside that bound.
"""

from __future__ import annotations

import numpy as np
import pyproj
from numpy.typing import ArrayLike

from app.roads.errors import RoadsError


class LocalProjection:
    """Transverse Mercator (k = 1, WGS84) centred on (``lon0_deg``, ``lat0_deg``).

    Parameters
    ----------
    lon0_deg, lat0_deg : float
        Centre of the plane in WGS84 degrees; it maps to (0, 0) m.
    """

    def __init__(self, lon0_deg: float, lat0_deg: float) -> None:
        lon0 = float(lon0_deg)
        lat0 = float(lat0_deg)
        if not (np.isfinite(lon0) and -180.0 <= lon0 <= 180.0):
            raise RoadsError(f"projection centre longitude {lon0_deg!r} is not in [-180, 180]")
        if not (np.isfinite(lat0) and -90.0 < lat0 < 90.0):
            raise RoadsError(f"projection centre latitude {lat0_deg!r} is not in (-90, 90)")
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
