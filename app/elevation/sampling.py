"""The `Dem` protocol and bilinear sampling of a regular grid with voids.

Grid convention: value ``grid[r, c]`` sits at pixel coordinates (col, row) = (c, r). Raster
formats differ in where that is on the ground (GeoTIFF pixel centres, SRTM grid points); the
readers convert to these coordinates themselves.

Voids (NaN): where the 2x2 neighbourhood of a point holds voids, the point takes the weighted
mean of its valid neighbours with the bilinear weights renormalised to sum to one, as long as
at least one valid neighbour has a non-zero weight; otherwise (the point sits on a void
sample, or all four are void) it is NaN. This keeps roads next to a single SRTM void sampled
instead of punching a hole of two pixels around every void, at the cost of a value that is no
longer a plane through the four corners.
"""

from __future__ import annotations

from typing import Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from app.elevation.errors import DemError

Interpolation = Literal["bilinear", "nearest"]

# Total weight of the valid neighbours below which a point counts as sitting on a void.
_MIN_VALID_WEIGHT = 1e-9


@runtime_checkable
class Dem(Protocol):
    """Anything that gives ground elevation at WGS84 points."""

    def elevation_m(self, lon_deg: np.ndarray, lat_deg: np.ndarray) -> np.ndarray:
        """Elevation at WGS84 points, metres; NaN where void or outside the DEM.

        Parameters
        ----------
        lon_deg, lat_deg : array_like, broadcastable

        Returns
        -------
        np.ndarray, float64, broadcast shape.
        """
        ...


def check_interpolation(interpolation: str) -> Interpolation:
    if interpolation not in ("bilinear", "nearest"):
        raise DemError(f"interpolation {interpolation!r} is not 'bilinear' or 'nearest'")
    return interpolation  # type: ignore[return-value]


def as_lonlat(lon_deg: ArrayLike, lat_deg: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Float64 lon/lat arrays of one broadcast shape; DemError when not numeric."""
    try:
        lon = np.asarray(lon_deg, dtype=np.float64)
        lat = np.asarray(lat_deg, dtype=np.float64)
        lon, lat = np.broadcast_arrays(lon, lat)
    except (TypeError, ValueError) as exc:
        raise DemError(f"lon_deg and lat_deg must be numeric arrays of one shape: {exc}") from None
    return lon, lat


def sample_grid(
    grid: np.ndarray,
    col: np.ndarray,
    row: np.ndarray,
    *,
    col_range: tuple[float, float],
    row_range: tuple[float, float],
    interpolation: Interpolation = "bilinear",
) -> np.ndarray:
    """Sample a 2-D grid at fractional pixel coordinates.

    Parameters
    ----------
    grid : (H, W) float array, NaN = void.
    col, row : np.ndarray, one shape
        Pixel coordinates, ``grid[r, c]`` at (c, r).
    col_range, row_range : (lo, hi)
        Pixel coordinates covered by the data; outside them the result is NaN. A range wider
        than [0, W-1] (a GeoTIFF's outer half pixel) is served by linear extrapolation from
        the two outermost rows/columns, which keeps a plane exact up to the raster's edge.
    interpolation : "bilinear" or "nearest"

    Returns
    -------
    np.ndarray, float64, shape of ``col``.
    """
    h, w = grid.shape
    col = np.asarray(col, dtype=np.float64)
    row = np.asarray(row, dtype=np.float64)
    out = np.full(col.shape, np.nan)
    eps = 1e-9  # points on the boundary, up to rounding, are inside
    inside = (
        (col >= col_range[0] - eps)
        & (col <= col_range[1] + eps)
        & (row >= row_range[0] - eps)
        & (row <= row_range[1] + eps)
    )
    if not inside.any():
        return out
    c = col[inside]
    r = row[inside]
    if interpolation == "nearest":
        ci = np.clip(np.floor(c + 0.5), 0, w - 1).astype(np.intp)
        ri = np.clip(np.floor(r + 0.5), 0, h - 1).astype(np.intp)
        out[inside] = grid[ri, ci]
        return out
    c0 = np.clip(np.floor(c), 0, max(w - 2, 0)).astype(np.intp)
    r0 = np.clip(np.floor(r), 0, max(h - 2, 0)).astype(np.intp)
    c1 = np.minimum(c0 + 1, w - 1)
    r1 = np.minimum(r0 + 1, h - 1)
    fc = c - c0 if w > 1 else np.zeros_like(c)
    fr = r - r0 if h > 1 else np.zeros_like(r)
    v00 = grid[r0, c0].astype(np.float64)
    v01 = grid[r0, c1].astype(np.float64)
    v10 = grid[r1, c0].astype(np.float64)
    v11 = grid[r1, c1].astype(np.float64)
    top = v00 + fc * (v01 - v00)
    bottom = v10 + fc * (v11 - v10)
    value = top + fr * (bottom - top)
    void = np.isnan(value)
    if void.any():
        # Renormalised weights of the valid neighbours (see the module docstring). Fractions are
        # clipped to [0, 1] first so that extrapolation weights never go negative here.
        fcv = np.clip(fc[void], 0.0, 1.0)
        frv = np.clip(fr[void], 0.0, 1.0)
        weights = np.stack(
            [(1 - fcv) * (1 - frv), fcv * (1 - frv), (1 - fcv) * frv, fcv * frv], axis=-1
        )
        values = np.stack([v00[void], v01[void], v10[void], v11[void]], axis=-1)
        valid = ~np.isnan(values)
        weights = np.where(valid, weights, 0.0)
        total = weights.sum(axis=-1)
        num = np.where(valid, weights * np.where(valid, values, 0.0), 0.0).sum(axis=-1)
        value[void] = np.where(
            total > _MIN_VALID_WEIGHT, num / np.where(total > 0, total, 1.0), np.nan
        )
    out[inside] = value
    return out
