"""SRTM ``.hgt`` tiles (plain or in a zip).

A tile named by its south-west corner (``N43E007``) covers [lon, lon + 1] x [lat, lat + 1]
degrees with 1201 x 1201 (3 arc-second) or 3601 x 3601 (1 arc-second) big-endian int16
samples, rows north to south. The samples are POINTS on the grid: row 0 is the north edge
(lat + 1), column 0 the west edge (lon), so neighbouring tiles share their edge rows. Heights
are metres above the EGM96 geoid; -32768 marks a void.
"""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from app.elevation.errors import DemError
from app.elevation.sampling import Interpolation, as_lonlat, check_interpolation, sample_grid

HGT_VOID = -32768
_NAME = re.compile(r"^([NS])(\d{2})([EW])(\d{3})", re.IGNORECASE)
_SIZES = {1201 * 1201 * 2: 1201, 3601 * 3601 * 2: 3601}


def parse_tile_name(name: str) -> tuple[int, int]:
    """(lon0_deg, lat0_deg) of the south-west corner from a name like ``N43E007.hgt``."""
    m = _NAME.match(Path(name).name)
    if m is None:
        raise DemError(
            f"SRTM tile name {name!r} does not start with its south-west corner, like N43E007"
        )
    lat = int(m.group(2)) * (1 if m.group(1).upper() == "N" else -1)
    lon = int(m.group(4)) * (1 if m.group(3).upper() == "E" else -1)
    if not (-90 <= lat < 90 and -180 <= lon < 180):
        raise DemError(f"SRTM tile name {name!r} is outside the globe")
    return lon, lat


class HgtDem:
    """One SRTM tile in memory.

    Parameters
    ----------
    path : str or Path
        ``N43E007.hgt`` or a ``.zip`` holding exactly one ``.hgt``.
    interpolation : "bilinear" (default) or "nearest"
        Nearest picks the closest grid point, as GraphHopper and most routers do.

    Attributes
    ----------
    lon0_deg, lat0_deg : int, the south-west corner.
    size : int, samples per side (1201 or 3601).
    elevation_grid_m : (size, size) float32, NaN for voids, row 0 north.
    """

    def __init__(self, path: str | Path, interpolation: Interpolation = "bilinear") -> None:
        self.path = Path(path)
        self.interpolation = check_interpolation(interpolation)
        if not self.path.is_file():
            raise DemError(f"DEM file not found: {self.path}")
        name, raw = self._read(self.path)
        self.lon0_deg, self.lat0_deg = parse_tile_name(name)
        if len(raw) not in _SIZES:
            raise DemError(
                f"SRTM tile {name}: {len(raw)} bytes is neither 1201^2 nor 3601^2 int16 samples"
            )
        self.size = _SIZES[len(raw)]
        heights = np.frombuffer(raw, dtype=">i2").reshape(self.size, self.size)
        grid = heights.astype(np.float32)
        grid[heights == HGT_VOID] = np.nan
        grid.setflags(write=False)
        self.elevation_grid_m = grid

    @staticmethod
    def _read(path: Path) -> tuple[str, bytes]:
        if path.suffix.lower() != ".zip":
            return path.name, path.read_bytes()
        try:
            with zipfile.ZipFile(path) as zf:
                members = [n for n in zf.namelist() if n.lower().endswith(".hgt")]
                if len(members) != 1:
                    raise DemError(
                        f"{path.name}: expected exactly one .hgt in the zip, found {len(members)}"
                    )
                return Path(members[0]).name, zf.read(members[0])
        except zipfile.BadZipFile:
            raise DemError(f"{path.name} is not a valid zip file") from None

    def __repr__(self) -> str:
        return f"HgtDem({str(self.path)!r}, corner=({self.lon0_deg}, {self.lat0_deg}), {self.size})"

    def pixel_coords(self, lon_deg: ArrayLike, lat_deg: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(col, row) of WGS84 points on the sample grid (integers at samples)."""
        steps = self.size - 1
        col = (np.asarray(lon_deg, dtype=np.float64) - self.lon0_deg) * steps
        row = (self.lat0_deg + 1 - np.asarray(lat_deg, dtype=np.float64)) * steps
        return col, row

    def elevation_m(self, lon_deg: ArrayLike, lat_deg: ArrayLike) -> np.ndarray:
        """Elevation at WGS84 points, metres above EGM96; NaN where void or off the tile (`Dem`)."""
        lon, lat = as_lonlat(lon_deg, lat_deg)
        col, row = self.pixel_coords(lon, lat)
        last = float(self.size - 1)
        return sample_grid(
            self.elevation_grid_m,
            col,
            row,
            col_range=(0.0, last),
            row_range=(0.0, last),
            interpolation=self.interpolation,
        )
