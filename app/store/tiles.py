"""Mapbox vector tiles of the road network and its published segments, XYZ Web Mercator.

Tile geometry comes from morecantile's ``WebMercatorQuad`` (the OGC tile matrix set of XYZ
tiles). On PostgreSQL one statement per tile selects, simplifies, clips and encodes
(ST_AsMVTGeom / ST_AsMVT over `map_lines`, the lines already in Web Mercator with their stored
summary: the SQL lives here); on SQLite,
`mapbox_vector_tile` does, with the same projection, simplification, clipping to the tile plus
its buffer and rounding to tile units, so that both answer the same tile. A zoom level's
`TileBudget` caps the features and sets the simplification.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import morecantile
import numpy as np
import pyproj
import shapely
from sqlalchemy import or_, select, text
from sqlalchemy.orm import Session

from app.store.models import SegmentEstimateRow, SegmentRow
from app.store.segments import BBox

TMS = morecantile.tms.get("WebMercatorQuad")
LAYER = "segments"  # the published segments, with their grade summary
# the segments of the road network that are not published, geometry only: with the published
# layer drawn over it, the offline basemap (a line is never sent twice)
ROADS_LAYER = "roads"
EXTENT = 4096
BUFFER = 64  # tile units drawn beyond the edge, so that lines join across tiles
MAX_ZOOM = 22  # deepest tile served (TileJSON maxzoom); clients overzoom beyond
# The published layer's attributes, in the order of the PostGIS statement's columns.
PROPERTIES = (
    "segment_id",
    "n_trips",
    "n_devices",
    "length_m",
    "grade_deg",
    "grade_pct",
    "max_grade_deg",
)


@dataclass(frozen=True)
class TileBudget:
    """What one tile of a zoom level may hold: at most `max_features` lines per layer (the
    longest first), each simplified with a tolerance of `simplify_units` tile units (of
    `EXTENT` per tile side), so that a low-zoom tile over a country stays small and fast.
    Lines shorter than the tolerance are left out: simplified, they would be a dot (at zoom 8
    the tolerance is about half a pixel of a 512-pixel tile, ~110 m of road at 45 degrees)."""

    max_features: int
    simplify_units: float

    def min_length_m(self, tile: morecantile.Tile) -> float:
        """The shortest segment (ground metres) drawn in `tile`: the tolerance at its centre's
        latitude (Web Mercator stretches distances by 1 / cos(latitude))."""
        bounds = TMS.xy_bounds(tile)
        units_m = (bounds.right - bounds.left) / EXTENT
        _, lat = TMS.lnglat((bounds.left + bounds.right) / 2, (bounds.bottom + bounds.top) / 2)
        return self.simplify_units * units_m * math.cos(math.radians(lat))


# (deepest zoom, budget), shallowest first; the last one applies to every deeper zoom
_BUDGETS = (
    (5, TileBudget(max_features=1_500, simplify_units=8.0)),
    (8, TileBudget(max_features=3_000, simplify_units=4.0)),
    (11, TileBudget(max_features=8_000, simplify_units=2.0)),
    (13, TileBudget(max_features=20_000, simplify_units=1.0)),
    (MAX_ZOOM, TileBudget(max_features=50_000, simplify_units=0.0)),
)


def tile_budget(z: int) -> TileBudget:
    """The feature cap and simplification of zoom `z`."""
    for deepest, budget in _BUDGETS:
        if z <= deepest:
            return budget
    return _BUDGETS[-1][1]


class InvalidTileError(ValueError):
    """z/x/y outside the tile pyramid."""


@dataclass(frozen=True)
class TileFeature:
    """One line of the layer: WGS84 geometry and its attributes (`PROPERTIES`; an attribute
    that is None is left out, MVT having no null)."""

    geom: shapely.LineString
    properties: dict[str, Any]


def tile_of(z: int, x: int, y: int) -> morecantile.Tile:
    """The tile z/x/y, or `InvalidTileError` saying why it does not exist."""
    if not TMS.minzoom <= z <= TMS.maxzoom:
        raise InvalidTileError(f"zoom {z} is outside {TMS.minzoom}..{TMS.maxzoom}")
    tile = morecantile.Tile(x, y, z)
    if x < 0 or y < 0 or not TMS.is_valid(tile):
        n = TMS.matrix(z).matrixWidth
        raise InvalidTileError(f"tile {z}/{x}/{y} does not exist: x and y must be in 0..{n - 1}")
    return tile


def tile_bbox(tile: morecantile.Tile) -> BBox:
    """Lon/lat bounds of the tile grown by the buffer (within the matrix set's extent): what
    may be drawn in it."""
    b, world = TMS.xy_bounds(tile), TMS.xy_bbox
    grow = (b.right - b.left) * BUFFER / EXTENT
    west, south = TMS.lnglat(max(b.left - grow, world.left), max(b.bottom - grow, world.bottom))
    east, north = TMS.lnglat(min(b.right + grow, world.right), min(b.top + grow, world.top))
    return BBox(west, south, east, north)


def render_tile(session: Session, tile: morecantile.Tile, *, min_devices: int) -> bytes:
    """The tile as Mapbox Vector Tile bytes: layer `ROADS_LAYER` (the unpublished segments) and
    layer `LAYER` (the published ones, `PROPERTIES`; an unknown grade is left out, MVT having no
    null), within the zoom's `tile_budget`; empty when no line falls in it."""
    budget = tile_budget(tile.z)
    if session.get_bind().dialect.name == "postgresql":
        return _render_postgis(session, tile, budget, min_devices)
    return _render_python(session, tile, budget, min_devices)


# One statement per tile, on `map_lines` (migration 0007: each segment's line in Web Mercator,
# its length, its estimate's device count and the attributes as the tile shows them, kept by
# triggers), so a tile joins nothing, projects nothing and rounds nothing. Each layer keeps its
# longest lines (ties by id in byte order, as on SQLite) whose box meets the tile's with its
# buffer, up to the zoom's cap; PostGIS simplifies (the budget's tile units, in metres at this
# zoom), clips and encodes them. The tile's numbers are written into the statement (never
# bound parameters), so that PostgreSQL plans each tile with them: a deep tile reads its few
# hundred lines through the GiST index, a low-zoom tile over many lines walks the length
# index and stops at the cap, and a prepared generic plan never picks one for the other.
_LAYER_SQL = """
    coalesce((SELECT ST_AsMVT(t, '{layer}', {extent}, 'geom') FROM (
        SELECT {columns}ST_AsMVTGeom(ST_Simplify(m.geom_3857, {tolerance_m!r}),
                                     ST_TileEnvelope({z}, {x}, {y}), {extent}, {buffer}, true)
               AS geom
        FROM map_lines m
        WHERE m.geom_3857 && ST_MakeEnvelope({left!r}, {bottom!r}, {right!r}, {top!r}, 3857)
          AND m.length_m >= {min_length_m!r} AND {which}
        ORDER BY m.length_m DESC, m.segment_id COLLATE "C"
        LIMIT {max_features}
    ) t WHERE t.geom IS NOT NULL), ''::bytea)"""
# the published layer's attributes (PROPERTIES, in order) as map_lines holds them
_PUBLISHED_COLUMNS = (
    "m.segment_id, m.n_trips, m.n_devices, m.shown_length_m AS length_m, m.grade_deg, "
    "m.grade_pct, m.max_grade_deg, "
)


def _tile_statement(tile: morecantile.Tile, budget: TileBudget, min_devices: int) -> str:
    """The tile's statement, its numbers written in (all computed here from integers, so
    nothing from the request is ever spliced into SQL)."""
    bounds, world = TMS.xy_bounds(tile), TMS.xy_bbox
    span_m = bounds.right - bounds.left
    grow_m = span_m * BUFFER / EXTENT
    common = {
        "extent": EXTENT,
        "buffer": BUFFER,
        "z": int(tile.z),
        "x": int(tile.x),
        "y": int(tile.y),
        "tolerance_m": float(budget.simplify_units * span_m / EXTENT),
        # the tile plus its buffer, within the matrix set's extent (as `tile_bbox`)
        "left": float(max(bounds.left - grow_m, world.left)),
        "bottom": float(max(bounds.bottom - grow_m, world.bottom)),
        "right": float(min(bounds.right + grow_m, world.right)),
        "top": float(min(bounds.top + grow_m, world.top)),
        "min_length_m": float(budget.min_length_m(tile)),
        "max_features": int(budget.max_features),
    }
    k = int(min_devices)
    roads = _LAYER_SQL.format(
        layer=ROADS_LAYER,
        columns="",
        which=f"(m.n_devices IS NULL OR m.n_devices < {k})",
        **common,
    )
    published = _LAYER_SQL.format(
        layer=LAYER, columns=_PUBLISHED_COLUMNS, which=f"m.n_devices >= {k}", **common
    )
    return f"SELECT {roads}\n    || {published}"


def _render_postgis(
    session: Session, tile: morecantile.Tile, budget: TileBudget, min_devices: int
) -> bytes:
    result = session.execute(text(_tile_statement(tile, budget, min_devices))).scalar()
    return bytes(result or b"")


@functools.cache
def _to_mercator() -> pyproj.Transformer:
    return pyproj.Transformer.from_crs(
        TMS.geographic_crs, pyproj.CRS.from_user_input(TMS.crs.to_wkt()), always_xy=True
    )


def _sqlite_rows(
    session: Session, tile: morecantile.Tile, budget: TileBudget, min_devices: int
) -> tuple[list[TileFeature], list[TileFeature]]:
    """(unpublished, published) segments long enough for the zoom whose bounding box overlaps
    the tile's, the longest first, each capped."""
    box = tile_bbox(tile)
    overlap = (
        SegmentRow.length_m >= budget.min_length_m(tile),
        SegmentRow.max_lon >= box.min_lon,
        SegmentRow.min_lon <= box.max_lon,
        SegmentRow.max_lat >= box.min_lat,
        SegmentRow.min_lat <= box.max_lat,
    )
    order = (SegmentRow.length_m.desc(), SegmentRow.segment_id)
    est = SegmentEstimateRow
    roads_stmt = (
        select(SegmentRow.geom)
        .outerjoin(est, est.segment_id == SegmentRow.segment_id)
        .where(*overlap, or_(est.n_devices.is_(None), est.n_devices < min_devices))
        .order_by(*order)
        .limit(budget.max_features)
    )
    roads = [TileFeature(geom, {}) for (geom,) in session.execute(roads_stmt)]
    published_stmt = (
        select(
            SegmentRow.geom,
            SegmentRow.segment_id,
            est.n_trips,
            est.n_devices,
            SegmentRow.length_m,
            est.mean_grade_deg,
            est.max_grade_deg,
        )
        .join(est, est.segment_id == SegmentRow.segment_id)
        .where(*overlap, est.n_devices >= min_devices)
        .order_by(*order)
        .limit(budget.max_features)
    )
    published = []
    for geom, seg_id, n_trips, n_devices, length_m, mean_deg, max_deg in session.execute(
        published_stmt
    ):
        pct = None if mean_deg is None else round(100 * math.tan(math.radians(mean_deg)), 2)
        values = (
            seg_id,
            n_trips,
            n_devices,
            round(length_m, 1),
            _round(mean_deg, 3),
            pct,
            _round(max_deg, 3),
        )
        published.append(TileFeature(geom, dict(zip(PROPERTIES, values, strict=True))))
    return roads, published


def _round(value: float | None, decimals: int) -> float | None:
    return None if value is None else round(value, decimals)


def _render_python(
    session: Session, tile: morecantile.Tile, budget: TileBudget, min_devices: int
) -> bytes:
    roads, published = _sqlite_rows(session, tile, budget, min_devices)
    layers = []
    for name, features in ((ROADS_LAYER, roads), (LAYER, published)):
        drawn = _draw(features, tile, budget.simplify_units)
        if drawn:
            layers.append({"name": name, "features": drawn})
    if not layers:
        return b""
    import mapbox_vector_tile

    return bytes(
        mapbox_vector_tile.encode(layers, default_options={"extents": EXTENT, "y_coord_down": True})
    )


def _draw(
    features: Sequence[TileFeature], tile: morecantile.Tile, simplify_units: float
) -> list[dict[str, Any]]:
    # Lines projected to Web Mercator, scaled to tile units (y down), simplified, clipped to
    # the tile plus its buffer, rounded to whole units; latitudes beyond the matrix set's are
    # clamped to it. The same steps as ST_AsMVTGeom, so that both databases draw alike.
    bounds = TMS.xy_bounds(tile)
    span = bounds.right - bounds.left
    min_lat, max_lat = TMS.bbox.bottom, TMS.bbox.top
    drawn = []
    for feature in features:
        coords = shapely.get_coordinates(feature.geom)
        mx, my = _to_mercator().transform(coords[:, 0], np.clip(coords[:, 1], min_lat, max_lat))
        px = (np.asarray(mx) - bounds.left) / span * EXTENT
        py = (bounds.top - np.asarray(my)) / span * EXTENT
        line = shapely.LineString(np.column_stack([px, py]))
        if simplify_units > 0:
            line = shapely.simplify(line, simplify_units, preserve_topology=False)
        line = shapely.clip_by_rect(line, -BUFFER, -BUFFER, EXTENT + BUFFER, EXTENT + BUFFER)
        line = shapely.set_precision(line, 1.0)
        if line.is_empty or line.length == 0:
            continue
        props = {k: v for k, v in feature.properties.items() if v is not None}
        drawn.append({"geometry": line, "properties": props})
    return drawn
