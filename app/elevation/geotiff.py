"""GeoTIFF DEMs in any CRS, and writing float32 GeoTIFFs.

Pixel coordinates are computed here rather than by rasterio's windowed resampling (measured
half a pixel off on a linear ramp): ``(col, row) = ~transform * (x, y) - 0.5``, because the
transform maps the *corner* of pixel (0, 0) while its value belongs to the pixel centre
(pixel-is-area). GDAL presents pixel-is-point GeoTIFFs with an area transform already, so the
same formula holds for both.
"""

from __future__ import annotations

from pathlib import Path

import affine
import numpy as np
import pyproj
import rasterio
from numpy.typing import ArrayLike
from rasterio.errors import RasterioError

from app.elevation.errors import DemError
from app.elevation.sampling import Interpolation, as_lonlat, check_interpolation, sample_grid


class GeoTiffDem:
    """A single-band elevation raster read into memory.

    Parameters
    ----------
    path : str or Path
        GeoTIFF with a CRS; band 1 is elevation in metres, its nodata value (and NaN) voids.
    interpolation : "bilinear" (default) or "nearest"

    Notes
    -----
    Points inside the raster's outer half pixel (beyond the last pixel centre but inside the
    bounds) are extrapolated linearly from the two outermost pixels; points outside the bounds
    are NaN. See `app.elevation.sampling` for voids.
    """

    def __init__(self, path: str | Path, interpolation: Interpolation = "bilinear") -> None:
        self.path = Path(path)
        self.interpolation = check_interpolation(interpolation)
        if not self.path.is_file():
            raise DemError(f"DEM file not found: {self.path}")
        try:
            with rasterio.open(self.path) as ds:
                if ds.count < 1:
                    raise DemError(f"DEM {self.path.name}: the raster has no bands")
                if ds.crs is None:
                    raise DemError(f"DEM {self.path.name}: the raster has no CRS")
                grid = ds.read(1).astype(np.float64)
                nodata = ds.nodata
                self.transform: affine.Affine = ds.transform
                self.crs = pyproj.CRS.from_user_input(ds.crs.to_wkt())
        except RasterioError as exc:
            raise DemError(f"cannot read DEM {self.path.name}: {exc}") from None
        if nodata is not None and not np.isnan(nodata):
            grid[grid == nodata] = np.nan
        self.elevation_grid_m = grid
        self.elevation_grid_m.setflags(write=False)
        self._inverse = ~self.transform
        wgs84 = pyproj.CRS.from_epsg(4326)
        self._to_crs = (
            None
            if self.crs.equals(wgs84, ignore_axis_order=True)
            else pyproj.Transformer.from_crs(wgs84, self.crs, always_xy=True)
        )

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the raster."""
        rows, cols = self.elevation_grid_m.shape
        return int(rows), int(cols)

    def __repr__(self) -> str:
        return f"GeoTiffDem({str(self.path)!r}, shape={self.shape}, crs={self.crs.to_string()!r})"

    def pixel_coords(self, x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(col, row) with pixel centres at integers for CRS coordinates (x, y)."""
        a = self._inverse
        xa = np.asarray(x, dtype=np.float64)
        ya = np.asarray(y, dtype=np.float64)
        col = a.a * xa + a.b * ya + a.c - 0.5  # half a pixel: transform maps the pixel corner
        row = a.d * xa + a.e * ya + a.f - 0.5
        return col, row

    def elevation_m(self, lon_deg: ArrayLike, lat_deg: ArrayLike) -> np.ndarray:
        """Elevation at WGS84 points, metres; NaN where void or outside the raster (`Dem`)."""
        lon, lat = as_lonlat(lon_deg, lat_deg)
        if self._to_crs is None:
            x, y = lon, lat
        else:
            x, y = self._to_crs.transform(lon, lat)
        col, row = self.pixel_coords(x, y)
        h, w = self.shape
        return sample_grid(
            self.elevation_grid_m,
            col,
            row,
            col_range=(-0.5, w - 0.5),
            row_range=(-0.5, h - 0.5),
            interpolation=self.interpolation,
        )


def write_geotiff(
    path: str | Path,
    elevation_m: ArrayLike,
    transform: affine.Affine,
    crs: str,
    nodata: float | None = -9999.0,
) -> None:
    """Write a single-band float32 elevation GeoTIFF (pixel-is-area).

    Parameters
    ----------
    path : str or Path
    elevation_m : (rows, cols) array, metres; NaN marks voids.
    transform : affine.Affine
        Maps (col, row) of pixel corners to CRS coordinates (row 0 is the top for a north-up
        raster with a negative ``e``).
    crs : str
        Anything pyproj / rasterio accept, e.g. ``"EPSG:4326"`` or ``"EPSG:32632"``.
    nodata : float or None
        Written in place of NaN and declared as the band's nodata; None keeps NaN.
    """
    grid = np.asarray(elevation_m, dtype=np.float64)
    if grid.ndim != 2 or grid.size == 0:
        raise DemError(f"elevation_m must be a non-empty 2-D array, got shape {grid.shape}")
    if not isinstance(transform, affine.Affine):
        raise DemError("transform must be an affine.Affine")
    try:
        crs_obj = pyproj.CRS.from_user_input(crs)
    except pyproj.exceptions.CRSError as exc:
        raise DemError(f"unknown CRS {crs!r}: {exc}") from None
    data = grid.astype(np.float32)
    if nodata is not None:
        data[np.isnan(data)] = np.float32(nodata)
    try:
        with rasterio.open(
            Path(path),
            "w",
            driver="GTiff",
            height=data.shape[0],
            width=data.shape[1],
            count=1,
            dtype="float32",
            crs=crs_obj.to_wkt(),
            transform=transform,
            nodata=nodata,
            compress="deflate",
        ) as ds:
            ds.write(data, 1)
            ds.update_tags(AREA_OR_POINT="Area")
    except RasterioError as exc:
        raise DemError(f"cannot write GeoTIFF {path}: {exc}") from None
