"""Several DEMs as one, and opening a DEM file or folder."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from app.elevation.errors import DemError
from app.elevation.geotiff import GeoTiffDem
from app.elevation.hgt import HgtDem
from app.elevation.sampling import Dem, Interpolation, as_lonlat, check_interpolation

GEOTIFF_SUFFIXES = (".tif", ".tiff")
HGT_SUFFIXES = (".hgt", ".hgt.zip", ".zip")


class DemMosaic:
    """DEMs tried in order: the first non-NaN elevation wins.

    Parameters
    ----------
    dems : sequence of Dem, at least one.
    """

    def __init__(self, dems: Sequence[Dem]) -> None:
        self.dems = list(dems)
        if not self.dems:
            raise DemError("a DEM mosaic needs at least one DEM")

    def __repr__(self) -> str:
        return f"DemMosaic({len(self.dems)} DEMs)"

    def elevation_m(self, lon_deg: ArrayLike, lat_deg: ArrayLike) -> np.ndarray:
        """Elevation at WGS84 points, metres; NaN where no DEM has a value (`Dem`)."""
        lon, lat = as_lonlat(lon_deg, lat_deg)
        flat_lon = lon.reshape(-1)
        flat_lat = lat.reshape(-1)
        out = np.full(flat_lon.shape, np.nan)
        todo = np.isfinite(flat_lon) & np.isfinite(flat_lat)
        for dem in self.dems:
            if not todo.any():
                break
            idx = np.flatnonzero(todo)
            values = np.asarray(dem.elevation_m(flat_lon[idx], flat_lat[idx]), dtype=np.float64)
            out[idx] = values
            todo[idx] = np.isnan(values)
        return out.reshape(lon.shape)


def _open_file(path: Path, interpolation: Interpolation) -> Dem:
    name = path.name.lower()
    if name.endswith(GEOTIFF_SUFFIXES):
        return GeoTiffDem(path, interpolation)
    if name.endswith(HGT_SUFFIXES):
        return HgtDem(path, interpolation)
    raise DemError(
        f"DEM file {path.name!r}: unknown type; expected "
        f"{', '.join(GEOTIFF_SUFFIXES + HGT_SUFFIXES)} or a folder of them"
    )


def open_dem(path: str | Path, interpolation: Interpolation = "bilinear") -> Dem:
    """Open a DEM file, or every DEM file of a folder as a mosaic.

    Parameters
    ----------
    path : str or Path
        A ``.tif`` / ``.tiff``, ``.hgt``, ``.hgt.zip`` / ``.zip`` file, or a folder holding such
        files (not searched recursively; other files are ignored; tiles are tried in name
        order).
    interpolation : "bilinear" (default) or "nearest"

    Returns
    -------
    Dem
    """
    p = Path(path)
    interpolation = check_interpolation(interpolation)
    if p.is_dir():
        files = sorted(
            f
            for f in p.iterdir()
            if f.is_file() and f.name.lower().endswith(GEOTIFF_SUFFIXES + HGT_SUFFIXES)
        )
        if not files:
            raise DemError(f"DEM folder {p} holds no .tif, .tiff, .hgt or .zip files")
        return DemMosaic([_open_file(f, interpolation) for f in files])
    if not p.exists():
        raise DemError(f"DEM file not found: {p}")
    return _open_file(p, interpolation)
