"""What the public reads publish: GeoJSON features, downloads, OSM tags and vector tiles.

Everything here reads what `/v1/segments` publishes (estimates with at least `min_devices`
distinct devices) and nothing more: no device ids, trip ids or per-trip times. Grades are
positive uphill when travelling in the geometry's direction, which for roads imported from OSM
is the way's direction (segments keep their way's vertex order).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import orjson
import shapely
from sqlalchemy.orm import Session

from app.store import Database
from app.store import segments as store_segments
from app.store import tiles as store_tiles
from app.store.segments import BBox, PublishedSegment

WORLD = BBox(-180.0, -90.0, 180.0, 90.0)
EXPORT_PAGE = 500
CSV_COLUMNS = ("segment_id", "distance_m", "grade_deg", "grade_pct", "spread_deg", "n_trips")

Page = tuple[list[PublishedSegment], str | None]


def nullable_list(values: np.ndarray, decimals: int = 3) -> list[float | None]:
    """float array -> JSON list, NaN -> null."""
    arr = np.round(np.asarray(values, dtype=np.float64), decimals)
    return [None if v != v else v for v in arr.tolist()]


def segment_feature(item: PublishedSegment, *, with_profile: bool) -> dict[str, Any]:
    """A published segment as the contract's GeoJSON Feature (section 4)."""
    seg, est = item.segment, item.estimate
    props: dict[str, Any] = {
        "segment_id": seg.segment_id,
        "road_id": seg.road_id,
        "length_m": round(seg.length_m, 3),
        "n_trips": est.n_trips,
        "n_devices": est.n_devices,
        "n_sources": est.n_sources,
        "coverage": round(est.coverage, 4),
        "method": est.method,
        "algorithm_version": est.algorithm_version,
        "updated_at": est.updated_at,
    }
    if with_profile:
        arrays = item.arrays()
        props["profile"] = {
            "step_m": est.step_m,
            "grade_deg": nullable_list(arrays["grade_deg"]),
            "spread_deg": nullable_list(arrays["spread_deg"]),
            "n_obs": nullable_list(arrays["n_obs"], 1),
        }
    return {
        "type": "Feature",
        "id": seg.segment_id,
        "geometry": {"type": "LineString", "coordinates": shapely.get_coordinates(seg.geom)},
        "properties": props,
    }


# --- grades ----------------------------------------------------------------------------------


def grade_pct(grade_deg: np.ndarray | float) -> np.ndarray:
    """Percent grade (100 * rise / run) of angles in degrees."""
    return 100.0 * np.tan(np.radians(grade_deg))


def mean_grade(item: PublishedSegment) -> tuple[float | None, float | None]:
    """(degrees, percent) of the mean rise over run where the profile is known: the
    elevation change along the known bins divided by their length (stored at aggregation,
    `SegmentEstimate.mean_grade_deg`)."""
    deg = item.estimate.mean_grade_deg
    if deg is None:
        return None, None
    return deg, float(grade_pct(deg))


def osm_incline(pct: float | None) -> str | None:
    """OSM ``incline`` value: percent, positive uphill in the way's direction, e.g. "4.2%"."""
    if pct is None:
        return None
    value = round(pct, 1)
    return "0%" if value == 0 else f"{value:g}%"


def _rounded(value: float | None, decimals: int) -> float | None:
    return None if value is None else round(value, decimals)


def export_feature(item: PublishedSegment, *, with_profile: bool) -> dict[str, Any]:
    """`segment_feature` with the mean grade and its OSM incline."""
    feat = segment_feature(item, with_profile=with_profile)
    deg, pct = mean_grade(item)
    feat["properties"].update(
        mean_grade_deg=_rounded(deg, 3),
        mean_grade_pct=_rounded(pct, 2),
        osm_incline=osm_incline(pct),
    )
    return feat


# --- pages of published segments -------------------------------------------------------------


def _pages(read: Callable[[str | None], Page]) -> Iterator[list[PublishedSegment]]:
    after: str | None = None
    while True:
        rows, after = read(after)
        if rows:
            yield rows
        if after is None:
            return


def published_pages(db: Database, min_devices: int, bbox: BBox) -> Iterator[list[PublishedSegment]]:
    """All published segments in `bbox`, page by page, each page read in its own short
    transaction (a long download holds no database snapshot)."""

    def read(after: str | None) -> Page:
        with db.unit_of_work(write=False) as session:
            return store_segments.published_in_bbox(
                session, bbox, min_devices=min_devices, after=after, limit=EXPORT_PAGE
            )

    return _pages(read)


# --- downloads -------------------------------------------------------------------------------


def geojson_chunks(
    db: Database, min_devices: int, bbox: BBox, *, with_profile: bool
) -> Iterator[bytes]:
    """One FeatureCollection of `export_feature`s, streamed."""
    yield b'{"type":"FeatureCollection","features":['
    first = True
    for page in published_pages(db, min_devices, bbox):
        for item in page:
            body = orjson.dumps(
                export_feature(item, with_profile=with_profile),
                option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_UTC_Z,
            )
            yield body if first else b"," + body
            first = False
    yield b"]}"


def _cell(value: float, decimals: int) -> str:
    return "" if not math.isfinite(value) else f"{round(value, decimals):g}"


def csv_chunks(db: Database, min_devices: int, bbox: BBox) -> Iterator[bytes]:
    """`CSV_COLUMNS`, one row per profile point (an unknown grade is an empty cell), a chunk
    per page."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for page in published_pages(db, min_devices, bbox):
        for item in page:
            arrays = item.arrays()
            grade, spread = arrays["grade_deg"], arrays["spread_deg"]
            pct = grade_pct(grade)
            step = item.estimate.step_m
            seg_id, n_trips = item.segment.segment_id, item.estimate.n_trips
            for i in range(grade.size):
                writer.writerow(
                    (
                        seg_id,
                        f"{round(i * step, 3):g}",
                        _cell(float(grade[i]), 3),
                        _cell(float(pct[i]), 2),
                        _cell(float(spread[i]), 3),
                        n_trips,
                    )
                )
        yield buf.getvalue().encode("utf-8")
        buf.seek(0)
        buf.truncate()
    if buf.tell():
        yield buf.getvalue().encode("utf-8")


# --- OSM -------------------------------------------------------------------------------------


def osm_tags(item: PublishedSegment) -> dict[str, Any]:
    """OSM tags for the segment's stretch of its way: ``incline`` in percent, positive uphill
    in the way's direction. For roads imported from OSM (road_id ``w<way id>``, segment id
    ``w<way id>:<first vertex>``) it names the way and the stretch's first and last vertex in
    it (where the way would be split to tag only this stretch)."""
    seg = item.segment
    deg, pct = mean_grade(item)
    incline = osm_incline(pct)
    way_id: int | None = None
    vertices: list[int] | None = None
    road, _, first = seg.segment_id.partition(":")
    if seg.road_id.startswith("w") and seg.road_id[1:].isdigit() and road == seg.road_id:
        way_id = int(seg.road_id[1:])
        if first.isdigit():
            n = len(shapely.get_coordinates(seg.geom))
            vertices = [int(first), int(first) + n - 1]
    return {
        "segment_id": seg.segment_id,
        "road_id": seg.road_id,
        "osm_way_id": way_id,
        "way_vertices": vertices,
        "direction": "forward",
        "length_m": round(seg.length_m, 3),
        "mean_grade_deg": _rounded(deg, 3),
        "mean_grade_pct": _rounded(pct, 2),
        "n_trips": item.estimate.n_trips,
        "n_devices": item.estimate.n_devices,
        "tags": {} if incline is None else {"incline": incline, "source:incline": "roadgrade"},
    }


# --- vector tiles ----------------------------------------------------------------------------


def vector_tile(session: Session, z: int, x: int, y: int, *, min_devices: int) -> bytes:
    """Tile z/x/y as a Mapbox vector tile (layers ``roads`` and ``segments``, app.store.tiles);
    `InvalidTileError` for a tile outside the pyramid."""
    return store_tiles.render_tile(session, store_tiles.tile_of(z, x, y), min_devices=min_devices)
