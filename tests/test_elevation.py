"""DEM sampling (GeoTIFF in any CRS, SRTM .hgt, mosaics) and grade from elevation (Eq. 6)."""

from __future__ import annotations

import math
import zipfile
from functools import cache
from pathlib import Path

import numpy as np
import pyproj
import pytest
import rasterio
from affine import Affine
from hypothesis import given, settings
from hypothesis import strategies as st

from app.elevation import (
    Dem,
    DemError,
    DemMosaic,
    GeoTiffDem,
    HgtDem,
    grade_from_elevation,
    open_dem,
    parse_tile_name,
    write_geotiff,
)
from app.elevation.sampling import sample_grid

try:
    from geo_helpers import shared_file
except ImportError:  # tests collected as a package
    from tests.geo_helpers import shared_file

MONACO_HGT = "osm-srtm-monaco/N43E007.hgt.zip"
ANDORRA_HGT = "osm-srtm-andorra/N42E001.hgt.zip"


@cache
def raw_tile(relative: str) -> np.ndarray:
    """The tile's int16 samples, read without app.elevation."""
    with zipfile.ZipFile(shared_file(relative)) as zf:
        (name,) = [n for n in zf.namelist() if n.endswith(".hgt")]
        data = zf.read(name)
    n = math.isqrt(len(data) // 2)
    return np.frombuffer(data, dtype=">i2").reshape(n, n)


# --------------------------------------------------------------------------- plane rasters
# Pixel sizes and slopes are powers of two, so the ramp's pixel values are exact in float32 and
# any error is the sampler's, not the file's.
RAMP_COLS, RAMP_ROWS = 40, 30
GEO_ORIGIN = (7.0, 44.0)
GEO_PIXEL_DEG = 1.0 / 64.0
UTM_ORIGIN = (370_048.0, 4_846_080.0)
UTM_PIXEL_M = 32.0


def geo_plane(lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
    return 100.0 + 32.0 * (lon - GEO_ORIGIN[0]) + 16.0 * (GEO_ORIGIN[1] - lat)


def utm_plane(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return 250.0 + (x - UTM_ORIGIN[0]) / 64.0 - (UTM_ORIGIN[1] - y) / 128.0


def ramp(transform: Affine, plane) -> np.ndarray:
    cols, rows = np.meshgrid(np.arange(RAMP_COLS) + 0.5, np.arange(RAMP_ROWS) + 0.5)
    x, y = transform @ (cols, rows)  # pixel centres
    return plane(np.asarray(x), np.asarray(y))


def probe_pixels(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(col, row) in pixel-corner units: random, at centres, on pixel edges, at raster edges."""
    n = 4000
    col = rng.uniform(0.0, RAMP_COLS, n)
    row = rng.uniform(0.0, RAMP_ROWS, n)
    ci = rng.integers(0, RAMP_COLS, 500).astype(float)
    ri = rng.integers(0, RAMP_ROWS, 500).astype(float)
    tiny = rng.uniform(-1e-7, 1e-7, (4, 500))
    col = np.concatenate([col, ci + 0.5 + tiny[0], ci + tiny[1], [0.0, RAMP_COLS, 0.0, 0.25]])
    row = np.concatenate([row, ri + 0.5 + tiny[2], ri + 0.5 + tiny[3], [0.0, RAMP_ROWS, 30, 0.1]])
    return np.clip(col, 0, RAMP_COLS), np.clip(row, 0, RAMP_ROWS)


def test_geotiff_bilinear_reproduces_a_plane_in_epsg4326(tmp_path: Path) -> None:
    transform = Affine.translation(*GEO_ORIGIN) @ Affine.scale(GEO_PIXEL_DEG, -GEO_PIXEL_DEG)
    path = tmp_path / "ramp4326.tif"
    write_geotiff(path, ramp(transform, geo_plane), transform, "EPSG:4326")
    dem = GeoTiffDem(path)
    col, row = probe_pixels(np.random.default_rng(1))
    lon, lat = transform @ (col, row)
    got = dem.elevation_m(np.asarray(lon), np.asarray(lat))
    want = geo_plane(np.asarray(lon), np.asarray(lat))
    assert np.isfinite(got).all()
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
    # Just outside the bounds there is no data.
    lon_out = GEO_ORIGIN[0] - 1e-6
    assert np.isnan(dem.elevation_m(np.array([lon_out]), np.array([43.9]))).all()


def test_geotiff_bilinear_reproduces_a_plane_in_utm(tmp_path: Path) -> None:
    transform = Affine.translation(*UTM_ORIGIN) @ Affine.scale(UTM_PIXEL_M, -UTM_PIXEL_M)
    path = tmp_path / "ramp_utm32n.tif"
    write_geotiff(path, ramp(transform, utm_plane), transform, "EPSG:32632")
    dem = GeoTiffDem(path)
    assert isinstance(dem, Dem)
    col, row = probe_pixels(np.random.default_rng(2))
    x, y = transform @ (col, row)
    to_lonlat = pyproj.Transformer.from_crs("EPSG:32632", "EPSG:4326", always_xy=True)
    lon, lat = to_lonlat.transform(np.asarray(x), np.asarray(y))
    got = dem.elevation_m(lon, lat)
    # Truth from the points' own UTM coordinates (the round trip lon/lat -> UTM adds < 1 nm).
    np.testing.assert_allclose(got, utm_plane(np.asarray(x), np.asarray(y)), rtol=0, atol=1e-6)
    # Pixel-corner coordinates without the half-pixel shift would be off by half a pixel of
    # slope: make sure the sampler is not.
    centre_lon, centre_lat = to_lonlat.transform(UTM_ORIGIN[0] + 16.0, UTM_ORIGIN[1] - 16.0)
    assert dem.elevation_m(centre_lon, centre_lat) == pytest.approx(
        utm_plane(np.array(UTM_ORIGIN[0] + 16.0), np.array(UTM_ORIGIN[1] - 16.0)), abs=1e-6
    )


def test_geotiff_voids_use_renormalised_valid_neighbours(tmp_path: Path) -> None:
    grid = np.arange(36, dtype=float).reshape(6, 6) * 2.0
    grid[2, 2] = np.nan  # a lone void
    grid[4:6, 4:6] = np.nan  # a 2x2 void block in the corner
    transform = Affine.translation(0.0, 6.0) @ Affine.scale(1.0, -1.0)
    path = tmp_path / "voids.tif"
    write_geotiff(path, grid, transform, "EPSG:4326", nodata=-9999.0)
    with rasterio.open(path) as ds:
        assert ds.nodata == -9999.0 and ds.dtypes[0] == "float32"
        assert (ds.read(1) == -9999.0).sum() == 5
    dem = GeoTiffDem(path)

    def at(col: float, row: float) -> float:
        x, y = transform @ (col + 0.5, row + 0.5)  # pixel-centre coordinates -> CRS
        return float(dem.elevation_m(np.array([x]), np.array([y]))[0])

    assert np.isnan(at(2.0, 2.0))  # on the void sample itself
    # Between the void (2,2) and valid (3,2),(2,3),(3,3): weights renormalised over the valid.
    fc, fr = 0.25, 0.5
    w = np.array([fc * (1 - fr), (1 - fc) * fr, fc * fr])
    v = np.array([grid[2, 3], grid[3, 2], grid[3, 3]])
    assert at(2.25, 2.5) == pytest.approx(float((w * v).sum() / w.sum()), abs=1e-9)
    assert np.isnan(at(4.5, 4.5))  # all four neighbours void
    assert np.isfinite(at(3.5, 3.5))  # one valid neighbour is enough
    assert at(3.5, 3.5) == pytest.approx((grid[3, 3] + grid[3, 4] + grid[4, 3]) / 3, abs=1e-9)
    # Away from voids it is plain bilinear on this ramp.
    assert at(0.3, 1.7) == pytest.approx(2.0 * (1.7 * 6 + 0.3), abs=1e-9)
    # nodata=None keeps NaN in the file, with the same result.
    path2 = tmp_path / "voids_nan.tif"
    write_geotiff(path2, grid, transform, "EPSG:4326", nodata=None)
    x, y = transform @ (2.75, 3.0)
    assert GeoTiffDem(path2).elevation_m(x, y) == pytest.approx(dem.elevation_m(x, y))


@settings(max_examples=200, deadline=None)
@given(
    col=st.floats(0.0, 4.0),
    row=st.floats(0.0, 3.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_bilinear_stays_within_its_neighbours(col: float, row: float, seed: int) -> None:
    grid = np.random.default_rng(seed).normal(100.0, 30.0, (4, 5))
    value = sample_grid(grid, np.array([col]), np.array([row]), col_range=(0, 4), row_range=(0, 3))[
        0
    ]
    c0, r0 = min(int(col), 3), min(int(row), 2)
    block = grid[r0 : r0 + 2, c0 : c0 + 2]
    assert block.min() - 1e-9 <= value <= block.max() + 1e-9


@pytest.mark.filterwarnings("ignore::rasterio.errors.NotGeoreferencedWarning")
def test_geotiff_errors(tmp_path: Path) -> None:
    with pytest.raises(DemError, match="not found"):
        GeoTiffDem(tmp_path / "nope.tif")
    junk = tmp_path / "junk.tif"
    junk.write_bytes(b"not a tiff")
    with pytest.raises(DemError, match=r"junk\.tif"):
        GeoTiffDem(junk)
    with rasterio.open(
        tmp_path / "nocrs.tif", "w", driver="GTiff", width=2, height=2, count=1, dtype="float32"
    ) as ds:
        ds.write(np.zeros((2, 2), np.float32), 1)
    with pytest.raises(DemError, match="no CRS"):
        GeoTiffDem(tmp_path / "nocrs.tif")
    with pytest.raises(DemError, match="2-D"):
        write_geotiff(tmp_path / "x.tif", np.zeros(3), Affine.identity(), "EPSG:4326")
    with pytest.raises(DemError, match="unknown CRS"):
        write_geotiff(tmp_path / "x.tif", np.zeros((2, 2)), Affine.identity(), "EPSG:0")
    with pytest.raises(DemError, match="interpolation"):
        GeoTiffDem(junk, interpolation="cubic")  # type: ignore[arg-type]


# --------------------------------------------------------------------------- SRTM tiles
def test_monaco_tile_matches_graphhopper_elevation() -> None:
    path = shared_file(MONACO_HGT)
    nearest = HgtDem(path, interpolation="nearest")
    assert (nearest.lon0_deg, nearest.lat0_deg, nearest.size) == (7, 43, 1201)
    # GraphHopperTest.testSRTMWithInstructions: node 43.7306797,7.4213823 is at 66 m.
    assert nearest.elevation_m(7.4213823, 43.7306797) == 66.0
    raw = raw_tile(MONACO_HGT)
    col = round((7.4213823 - 7) * 1200)
    row = round((44 - 43.7306797) * 1200)
    assert raw[row, col] == 66
    bilinear = HgtDem(path).elevation_m(7.4213823, 43.7306797)
    block = raw[row - 1 : row + 2, col - 1 : col + 2]
    assert block.min() <= bilinear <= block.max()


@pytest.mark.parametrize("relative", [MONACO_HGT, ANDORRA_HGT])
def test_tile_samples_are_points_on_the_degree_grid(relative: str) -> None:
    dem = HgtDem(shared_file(relative))
    raw = raw_tile(relative)
    rng = np.random.default_rng(3)
    rows = rng.integers(0, 1201, 3000)
    cols = rng.integers(0, 1201, 3000)
    rows[:4] = [0, 0, 1200, 1200]
    cols[:4] = [0, 1200, 0, 1200]
    lon = dem.lon0_deg + cols / 1200.0
    lat = dem.lat0_deg + 1 - rows / 1200.0  # row 0 is the north edge
    got = dem.elevation_m(lon, lat)
    want = raw[rows, cols].astype(float)
    void = want == -32768
    np.testing.assert_allclose(got[~void], want[~void], rtol=0, atol=1e-6)
    assert np.isnan(got[void]).all()
    # Half-way between two samples, bilinear is their mean.
    ok = (rows < 1200) & ~void & (raw[np.minimum(rows + 1, 1200), cols] != -32768)
    mid = dem.elevation_m(lon[ok], lat[ok] - 0.5 / 1200.0)
    np.testing.assert_allclose(mid, 0.5 * (want[ok] + raw[rows[ok] + 1, cols[ok]]), atol=1e-9)
    # Off the tile there is no data.
    assert np.isnan(dem.elevation_m(dem.lon0_deg - 1e-6, dem.lat0_deg + 0.5))
    assert np.isnan(dem.elevation_m(dem.lon0_deg + 0.5, dem.lat0_deg + 1 + 1e-6))


@pytest.mark.parametrize(("relative", "n_void"), [(MONACO_HGT, 1595), (ANDORRA_HGT, 7652)])
def test_tile_voids_are_nan(relative: str, n_void: int) -> None:
    dem = HgtDem(shared_file(relative))
    raw = raw_tile(relative)
    assert int(np.isnan(dem.elevation_grid_m).sum()) == n_void == int((raw == -32768).sum())
    rows, cols = np.nonzero(raw == -32768)
    lon = dem.lon0_deg + cols / 1200.0
    lat = dem.lat0_deg + 1 - rows / 1200.0
    assert np.isnan(dem.elevation_m(lon, lat)).all()
    assert np.isnan(HgtDem(shared_file(relative), "nearest").elevation_m(lon, lat)).all()
    # Inside a block of four voids the point is NaN; next to a valid sample it is not.
    block = (
        (raw[:-1, :-1] == -32768)
        & (raw[1:, :-1] == -32768)
        & (raw[:-1, 1:] == -32768)
        & (raw[1:, 1:] == -32768)
    )
    br, bc = np.nonzero(block)
    assert br.size > 0
    centre = dem.elevation_m(dem.lon0_deg + (bc + 0.5) / 1200, dem.lat0_deg + 1 - (br + 0.5) / 1200)
    assert np.isnan(centre).all()
    lone = np.nonzero(
        (raw[1:-1, 1:-1] == -32768) & (raw[1:-1, 2:] != -32768) & (raw[2:, 1:-1] != -32768)
    )
    r, c = lone[0][0] + 1, lone[1][0] + 1
    near = dem.elevation_m(dem.lon0_deg + (c + 0.5) / 1200, dem.lat0_deg + 1 - (r + 0.5) / 1200)
    assert np.isfinite(near)


def test_andorra_tile_range_and_mountain_roads() -> None:
    dem = HgtDem(shared_file(ANDORRA_HGT))
    assert (dem.lon0_deg, dem.lat0_deg) == (1, 42)
    assert np.nanmin(dem.elevation_grid_m) == 349.0
    assert np.nanmax(dem.elevation_grid_m) == 3100.0
    # Andorra la Vella lies in a valley around 1000-1100 m; Pas de la Casa above 2000 m.
    assert 950 < dem.elevation_m(1.5218, 42.5063) < 1200
    assert dem.elevation_m(1.7330, 42.5425) > 1950


def test_hgt_errors(tmp_path: Path) -> None:
    assert parse_tile_name("S12W077.hgt") == (-77, -12)
    assert parse_tile_name("n43e007.hgt") == (7, 43)
    with pytest.raises(DemError, match="south-west corner"):
        parse_tile_name("tile.hgt")
    bad = tmp_path / "N43E007.hgt"
    bad.write_bytes(b"\x00" * 1000)
    with pytest.raises(DemError, match="1000 bytes"):
        HgtDem(bad)
    named = tmp_path / "elevation.hgt"
    named.write_bytes(b"\x00" * (1201 * 1201 * 2))
    with pytest.raises(DemError, match="south-west corner"):
        HgtDem(named)
    two = tmp_path / "two.zip"
    with zipfile.ZipFile(two, "w") as zf:
        zf.writestr("N01E001.hgt", b"")
        zf.writestr("N01E002.hgt", b"")
    with pytest.raises(DemError, match="exactly one"):
        HgtDem(two)
    notzip = tmp_path / "N01E001.hgt.zip"
    notzip.write_bytes(b"PK nonsense")
    with pytest.raises(DemError, match="not a valid zip"):
        HgtDem(notzip)


def test_small_synthetic_hgt_tile(tmp_path: Path) -> None:
    heights = np.arange(1201 * 1201, dtype=np.int64).reshape(1201, 1201) % 3000
    heights[10, 20] = -32768
    path = tmp_path / "S01W002.hgt"
    path.write_bytes(heights.astype(">i2").tobytes())
    dem = HgtDem(path)
    assert (dem.lon0_deg, dem.lat0_deg) == (-2, -1)
    assert dem.elevation_m(-2 + 5 / 1200, 0 - 7 / 1200) == heights[7, 5]
    assert np.isnan(dem.elevation_m(-2 + 20 / 1200, 0 - 10 / 1200))


# --------------------------------------------------------------------------- mosaic and open_dem
def two_tiles(tmp_path: Path) -> tuple[Path, Path, Affine, Affine]:
    """West tile with a void, east tile overlapping its east half."""
    west_t = Affine.translation(0.0, 2.0) @ Affine.scale(0.25, -0.25)
    east_t = Affine.translation(1.0, 2.0) @ Affine.scale(0.25, -0.25)
    west = np.full((8, 8), 10.0)
    west[2, 6] = np.nan
    east = np.full((8, 8), 20.0)
    a = tmp_path / "a_west.tif"
    b = tmp_path / "b_east.tif"
    write_geotiff(a, west, west_t, "EPSG:4326")
    write_geotiff(b, east, east_t, "EPSG:4326")
    return a, b, west_t, east_t


def test_mosaic_first_non_nan_wins(tmp_path: Path) -> None:
    a, b, west_t, _ = two_tiles(tmp_path)
    mosaic = DemMosaic([GeoTiffDem(a), GeoTiffDem(b)])
    void_x, void_y = west_t @ (6.5, 2.5)
    lon = np.array([0.3, 1.5, 2.5, void_x, 3.5, np.nan])
    lat = np.array([1.0, 1.0, 1.0, void_y, 1.0, 1.0])
    got = mosaic.elevation_m(lon, lat)
    np.testing.assert_array_equal(got[:4], [10.0, 10.0, 20.0, 20.0])
    assert np.isnan(got[4:]).all()
    reverse = DemMosaic([GeoTiffDem(b), GeoTiffDem(a)])
    assert reverse.elevation_m(1.5, 1.0) == 20.0
    assert mosaic.elevation_m(lon.reshape(2, 3), lat.reshape(2, 3)).shape == (2, 3)
    with pytest.raises(DemError, match="at least one"):
        DemMosaic([])


def test_open_dem_files_and_folders(tmp_path: Path) -> None:
    a, _, _, _ = two_tiles(tmp_path)
    (tmp_path / "README.txt").write_text("ignored")
    assert isinstance(open_dem(a), GeoTiffDem)
    folder = open_dem(tmp_path)
    assert isinstance(folder, DemMosaic) and len(folder.dems) == 2
    np.testing.assert_array_equal(folder.elevation_m([0.3, 2.5], [1.0, 1.0]), [10.0, 20.0])
    # A folder of real SRTM tiles (linked, not copied) covers both countries.
    tiles = tmp_path / "srtm"
    tiles.mkdir()
    for rel in (MONACO_HGT, ANDORRA_HGT):
        src = shared_file(rel)
        (tiles / src.name).symlink_to(src)
    srtm = open_dem(tiles)
    values = srtm.elevation_m(np.array([7.4213823, 1.5218]), np.array([43.7306797, 42.5063]))
    assert 40 < values[0] < 90 and 950 < values[1] < 1200
    assert isinstance(open_dem(tiles / "N43E007.hgt.zip"), HgtDem)
    with pytest.raises(DemError, match="not found"):
        open_dem(tmp_path / "missing.tif")
    with pytest.raises(DemError, match="unknown type"):
        open_dem(tmp_path / "README.txt")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DemError, match="holds no"):
        open_dem(empty)


# --------------------------------------------------------------------------- grade, Eq. 6
def test_grade_of_a_constant_slope_is_exact_everywhere() -> None:
    theta_deg = 4.0
    d = np.cumsum(np.r_[0.0, np.random.default_rng(4).uniform(0.5, 3.0, 400)])
    z = 120.0 + d * np.sin(np.radians(theta_deg))
    grade = grade_from_elevation(d, z, window_m=60.0)
    np.testing.assert_allclose(grade, theta_deg, atol=1e-9)


def test_grade_window_is_centred_and_shrinks_at_the_ends() -> None:
    d = np.arange(0.0, 201.0, 1.0)
    z = 0.001 * d**2  # grade changes along the road
    grade = grade_from_elevation(d, z, window_m=40.0)
    # Centred window: the gain over [d-20, d+20] of a parabola is 0.001 * 80 * d.
    i = 100
    assert grade[i] == pytest.approx(np.degrees(np.arcsin(0.001 * 80 * d[i] / 40)), abs=1e-9)
    # At the start the window is [0, 20].
    assert grade[0] == pytest.approx(np.degrees(np.arcsin(0.001 * 400 / 20)), abs=1e-9)
    assert grade[-1] == pytest.approx(np.degrees(np.arcsin(0.001 * (200**2 - 180**2) / 20)))


def test_grade_nan_handling_and_errors() -> None:
    d = np.arange(0.0, 100.0, 2.0)
    z = 0.05 * d
    z[20] = np.nan
    grade = grade_from_elevation(d, z, window_m=10.0)
    # NaN at the void and where a window end (d +- 5 m) falls next to it; a void strictly
    # inside a window does not enter Eq. 6.
    assert np.flatnonzero(np.isnan(grade)).tolist() == [17, 18, 20, 22, 23]
    assert np.isnan(grade_from_elevation([0.0, 1.0], [0.0, 5.0], 1.0)).all()  # |E_D| > D
    with pytest.raises(DemError, match="strictly increasing"):
        grade_from_elevation([0.0, 1.0, 1.0], [0.0, 1.0, 2.0], 10.0)
    with pytest.raises(DemError, match="window_m"):
        grade_from_elevation([0.0, 1.0], [0.0, 1.0], 0.0)
    with pytest.raises(DemError, match="one length"):
        grade_from_elevation([0.0, 1.0], [0.0], 10.0)
    assert grade_from_elevation([], [], 10.0).shape == (0,)
