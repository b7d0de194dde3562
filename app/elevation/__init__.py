"""Ground elevation from DEMs (GeoTIFF in any CRS, SRTM .hgt) and grade from elevation (Eq. 6).

See `app.elevation.sampling` for the bilinear sampling and its treatment of voids.
"""

from app.elevation.errors import DemError
from app.elevation.geotiff import GeoTiffDem, write_geotiff
from app.elevation.grade import grade_from_elevation
from app.elevation.hgt import HgtDem, parse_tile_name
from app.elevation.mosaic import DemMosaic, open_dem
from app.elevation.sampling import Dem, Interpolation

__all__ = [
    "Dem",
    "DemError",
    "DemMosaic",
    "GeoTiffDem",
    "HgtDem",
    "Interpolation",
    "grade_from_elevation",
    "open_dem",
    "parse_tile_name",
    "write_geotiff",
]
