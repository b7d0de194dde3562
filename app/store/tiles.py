"""Mapbox vector tiles of published segments, in the XYZ scheme of Web Mercator.

Tile geometry comes from morecantile's ``WebMercatorQuad`` (the OGC tile matrix set of XYZ
tiles). On PostgreSQL, PostGIS projects, clips and encodes (ST_AsMVTGeom / ST_AsMVT: the SQL
lives here); on SQLite, `mapbox_vector_tile` does, with the same projection, clipping to the
tile plus its buffer and rounding to tile units, so that both answer the same tile.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import morecantile
import numpy as np
import pyproj
import shapely
from sqlalchemy import text
from sqlalchemy.orm import Session

from app.store.segments import BBox

TMS = morecantile.tms.get("WebMercatorQuad")
LAYER = "segments"
EXTENT = 4096
BUFFER = 64  # tile units drawn beyond the edge, so that lines join across tiles
# The layer's attributes, in the order of the PostGIS statement's columns.
PROPERTIES = ("segment_id", "n_trips", "n_devices", "length_m", "grade_deg", "grade_pct")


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


def encode_tile(session: Session, features: Sequence[TileFeature], tile: morecantile.Tile) -> bytes:
    """The tile as Mapbox Vector Tile bytes; empty when no line falls in it."""
    if not features:
        return b""
    if session.get_bind().dialect.name == "postgresql":
        return _encode_postgis(session, features, tile)
    return _encode_python(features, tile)


_POSTGIS_MVT = text(
    """
    WITH f AS (
        SELECT * FROM unnest(
            CAST(:wkb AS bytea[]), CAST(:segment_id AS text[]), CAST(:n_trips AS integer[]),
            CAST(:n_devices AS integer[]), CAST(:length_m AS float8[]),
            CAST(:grade_deg AS float8[]), CAST(:grade_pct AS float8[])
        ) AS t(wkb, segment_id, n_trips, n_devices, length_m, grade_deg, grade_pct)
    ), q AS (
        SELECT segment_id, n_trips, n_devices, length_m, grade_deg, grade_pct,
               ST_AsMVTGeom(
                   ST_Transform(ST_SetSRID(ST_GeomFromWKB(wkb), 4326), 3857),
                   ST_TileEnvelope(:z, :x, :y), :extent, :buffer, true
               ) AS geom
        FROM f
    )
    SELECT ST_AsMVT(q, :layer, :extent, 'geom') FROM q WHERE geom IS NOT NULL
    """
)


def _encode_postgis(
    session: Session, features: Sequence[TileFeature], tile: morecantile.Tile
) -> bytes:
    columns: dict[str, Any] = {
        name: [f.properties.get(name) for f in features] for name in PROPERTIES
    }
    result = session.execute(
        _POSTGIS_MVT,
        {
            "wkb": [shapely.to_wkb(f.geom) for f in features],
            **columns,
            "z": tile.z,
            "x": tile.x,
            "y": tile.y,
            "extent": EXTENT,
            "buffer": BUFFER,
            "layer": LAYER,
        },
    ).scalar()
    return bytes(result or b"")


@functools.cache
def _to_mercator() -> pyproj.Transformer:
    return pyproj.Transformer.from_crs(
        TMS.geographic_crs, pyproj.CRS.from_user_input(TMS.crs.to_wkt()), always_xy=True
    )


def _encode_python(features: Sequence[TileFeature], tile: morecantile.Tile) -> bytes:
    # Lines projected to Web Mercator, scaled to tile units (y down), clipped to the tile plus
    # its buffer, rounded to whole units; latitudes beyond the matrix set's are clamped to it.
    import mapbox_vector_tile

    bounds = TMS.xy_bounds(tile)
    span = bounds.right - bounds.left
    min_lat, max_lat = TMS.bbox.bottom, TMS.bbox.top
    drawn = []
    for feature in features:
        coords = shapely.get_coordinates(feature.geom)
        mx, my = _to_mercator().transform(coords[:, 0], np.clip(coords[:, 1], min_lat, max_lat))
        px = (np.asarray(mx) - bounds.left) / span * EXTENT
        py = (bounds.top - np.asarray(my)) / span * EXTENT
        line = shapely.clip_by_rect(
            shapely.LineString(np.column_stack([px, py])),
            -BUFFER,
            -BUFFER,
            EXTENT + BUFFER,
            EXTENT + BUFFER,
        )
        line = shapely.set_precision(line, 1.0)
        if line.is_empty or line.length == 0:
            continue
        props = {k: v for k, v in feature.properties.items() if v is not None}
        drawn.append({"geometry": line, "properties": props})
    if not drawn:
        return b""
    return bytes(
        mapbox_vector_tile.encode(
            [{"name": LAYER, "features": drawn}],
            default_options={"extents": EXTENT, "y_coord_down": True},
        )
    )
