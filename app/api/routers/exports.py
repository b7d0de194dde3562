"""Public exports of the published grades: GeoJSON and CSV downloads, OSM tags, vector tiles.

Everything here reads what `/v1/segments` publishes (estimates with at least
ROADGRADE_MIN_DEVICES distinct devices) and nothing more: no device ids, trip ids or per-trip
times. Grades are positive uphill when travelling in the geometry's direction, which for roads
imported from OSM is the way's direction (segments keep their way's vertex order).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterator
from typing import Annotated, Any

import numpy as np
import orjson
import shapely
from fastapi import APIRouter, Query, Response
from fastapi.responses import StreamingResponse
from sqlalchemy.orm import Session

from app.api.deps import DatabaseDep, SessionDep, SettingsDep
from app.api.errors import BadRequestError, NotFoundError
from app.api.responses import FastJSONResponse
from app.api.routers.segments import feature, parse_bbox
from app.store import Database
from app.store import segments as store_segments
from app.store.segments import BBox, PublishedSegment
from app.store.tiles import postgis_tile

router = APIRouter(prefix="/v1", tags=["exports"])

MVT_MEDIA_TYPE = "application/vnd.mapbox-vector-tile"
MVT_LAYER = "segments"
MVT_EXTENT = 4096
MVT_BUFFER = 64  # tile units drawn beyond the edge, so that lines join across tiles
MAX_ZOOM = 24
WEB_MERCATOR_RADIUS_M = 6_378_137.0
MAX_MERCATOR_LAT = 85.0511287798066
WORLD = BBox(-180.0, -90.0, 180.0, 90.0)
EXPORT_PAGE = 500
CSV_COLUMNS = ("segment_id", "distance_m", "grade_deg", "grade_pct", "spread_deg", "n_trips")


# --- grades --------------------------------------------------------------------------------


def grade_pct(grade_deg: np.ndarray | float) -> np.ndarray:
    """Percent grade (100 * rise / run) of angles in degrees."""
    return 100.0 * np.tan(np.radians(grade_deg))


def mean_grade(item: PublishedSegment) -> tuple[float | None, float | None]:
    """(degrees, percent) of the mean rise over run where the profile is known: the
    elevation change along the known bins divided by their length."""
    grade = item.arrays()["grade_deg"]
    known = np.isfinite(grade)
    if not known.any():
        return None, None
    pct = float(np.mean(grade_pct(grade[known])))
    return math.degrees(math.atan(pct / 100.0)), pct


def osm_incline(pct: float | None) -> str | None:
    """OSM ``incline`` value: percent, positive uphill in the way's direction, e.g. "4.2%"."""
    if pct is None:
        return None
    value = round(pct, 1)
    return "0%" if value == 0 else f"{value:g}%"


def summary_properties(item: PublishedSegment) -> dict[str, Any]:
    deg, pct = mean_grade(item)
    return {
        "mean_grade_deg": None if deg is None else round(deg, 3),
        "mean_grade_pct": None if pct is None else round(pct, 2),
        "osm_incline": osm_incline(pct),
    }


def export_feature(item: PublishedSegment, *, with_profile: bool) -> dict[str, Any]:
    feat = feature(item, with_profile=with_profile)
    feat["properties"].update(summary_properties(item))
    return feat


def published_pages(db: Database, min_devices: int, bbox: BBox) -> Iterator[list[PublishedSegment]]:
    """All published segments in `bbox`, page by page, each page read in its own short
    transaction (a long download holds no database snapshot)."""
    after: str | None = None
    while True:
        with db.unit_of_work(write=False) as session:
            rows, next_id = store_segments.published_in_bbox(
                session, bbox, min_devices=min_devices, after=after, limit=EXPORT_PAGE
            )
        if rows:
            yield rows
        if next_id is None:
            return
        after = next_id


def _optional_bbox(raw: str | None) -> BBox:
    # A download streams, so it is not held to the area cap of /v1/segments.
    return WORLD if raw is None else parse_bbox(raw, max_area_deg2=math.inf)


# --- GeoJSON and CSV -------------------------------------------------------------------------


@router.get(
    "/segments.geojson",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {"application/geo+json": {}},
            "description": "FeatureCollection as in the contract's section 4, streamed; "
            "properties add mean_grade_deg, mean_grade_pct and osm_incline",
        },
        422: {"description": "Bad bbox"},
    },
)
def export_geojson(
    db: DatabaseDep,
    settings: SettingsDep,
    profile: Annotated[bool, Query(description="Include each segment's profile")] = True,
    bbox: Annotated[
        str | None, Query(description="minlon,minlat,maxlon,maxlat; default: everything")
    ] = None,
) -> StreamingResponse:
    """Every published segment (or those in `bbox`) as one GeoJSON download."""
    box = _optional_bbox(bbox)

    def chunks() -> Iterator[bytes]:
        yield b'{"type":"FeatureCollection","features":['
        first = True
        for page in published_pages(db, settings.privacy.min_devices, box):
            for item in page:
                body = orjson.dumps(
                    export_feature(item, with_profile=profile),
                    option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_UTC_Z,
                )
                yield body if first else b"," + body
                first = False
        yield b"]}"

    return StreamingResponse(
        chunks(),
        media_type="application/geo+json",
        headers={"Content-Disposition": 'attachment; filename="roadgrade-segments.geojson"'},
    )


def _cell(value: float, decimals: int) -> str:
    return "" if not math.isfinite(value) else f"{round(value, decimals):g}"


@router.get(
    "/segments.csv",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {"text/csv": {}},
            "description": "One row per profile point: " + ", ".join(CSV_COLUMNS),
        }
    },
)
def export_csv(
    db: DatabaseDep,
    settings: SettingsDep,
    bbox: Annotated[
        str | None, Query(description="minlon,minlat,maxlon,maxlat; default: everything")
    ] = None,
) -> StreamingResponse:
    """All published profiles, one row per point; an unknown grade is an empty cell."""
    box = _optional_bbox(bbox)

    def chunks() -> Iterator[bytes]:
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(CSV_COLUMNS)
        for page in published_pages(db, settings.privacy.min_devices, box):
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

    return StreamingResponse(
        chunks(),
        media_type="text/csv; charset=utf-8",
        headers={"Content-Disposition": 'attachment; filename="roadgrade-profiles.csv"'},
    )


# --- OSM -----------------------------------------------------------------------------------


@router.get("/segments/{segment_id}/osm", responses={404: {"description": "Not published"}})
def segment_osm(segment_id: str, session: SessionDep, settings: SettingsDep) -> FastJSONResponse:
    """OSM tags for the segment's stretch of its way: ``incline`` in percent, positive uphill
    in the way's direction. For roads imported from OSM (road_id ``w<way id>``) the answer
    names the way and the stretch's vertices in it (the way may need splitting there)."""
    item = store_segments.get_published(session, segment_id, settings.privacy.min_devices)
    if item is None:
        raise NotFoundError(f"no published estimate for segment {segment_id!r}")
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
    tags = {} if incline is None else {"incline": incline, "source:incline": "roadgrade"}
    return FastJSONResponse(
        {
            "segment_id": seg.segment_id,
            "road_id": seg.road_id,
            "osm_way_id": way_id,
            "way_vertices": vertices,
            "direction": "forward",
            "length_m": round(seg.length_m, 3),
            "mean_grade_deg": None if deg is None else round(deg, 3),
            "mean_grade_pct": None if pct is None else round(pct, 2),
            "n_trips": item.estimate.n_trips,
            "n_devices": item.estimate.n_devices,
            "tags": tags,
        }
    )


# --- vector tiles ----------------------------------------------------------------------------


def tile_bbox(z: int, x: int, y: int, buffer: float = 0.0) -> BBox:
    """Lon/lat bounds of tile z/x/y, grown by `buffer` tile widths on each side."""
    n = 2.0**z

    def lon(i: float) -> float:
        return i / n * 360.0 - 180.0

    def lat(j: float) -> float:
        return math.degrees(math.atan(math.sinh(math.pi * (1.0 - 2.0 * j / n))))

    return BBox(
        max(lon(x - buffer), -180.0),
        max(lat(y + 1 + buffer), -90.0),
        min(lon(x + 1 + buffer), 180.0),
        min(lat(y - buffer), 90.0),
    )


def _mercator(lon: np.ndarray, lat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lat = np.clip(lat, -MAX_MERCATOR_LAT, MAX_MERCATOR_LAT)
    x = WEB_MERCATOR_RADIUS_M * np.radians(lon)
    y = WEB_MERCATOR_RADIUS_M * np.log(np.tan(np.pi / 4.0 + np.radians(lat) / 2.0))
    return x, y


def _tile_props(item: PublishedSegment) -> dict[str, Any]:
    deg, pct = mean_grade(item)
    props: dict[str, Any] = {
        "segment_id": item.segment.segment_id,
        "n_trips": item.estimate.n_trips,
        "n_devices": item.estimate.n_devices,
        "length_m": round(item.segment.length_m, 1),
    }
    # MVT has no null: an unknown mean grade is left out
    if deg is not None and pct is not None:
        props["grade_deg"] = round(deg, 3)
        props["grade_pct"] = round(pct, 2)
    return props


def encode_tile_postgis(
    session: Session, items: list[PublishedSegment], z: int, x: int, y: int
) -> bytes:
    """The tile with PostGIS's ST_AsMVT / ST_AsMVTGeom (production). The published rows are
    chosen by the store as everywhere else; PostGIS only projects, clips and encodes them."""
    return postgis_tile(
        session,
        [_tile_props(i) for i in items],
        [shapely.to_wkb(i.segment.geom) for i in items],
        z,
        x,
        y,
        extent=MVT_EXTENT,
        buffer=MVT_BUFFER,
        layer=MVT_LAYER,
    )


def encode_tile_python(items: list[PublishedSegment], z: int, x: int, y: int) -> bytes:
    """The tile with mapbox_vector_tile (the embedded default's encoder): lines projected to
    Web Mercator, scaled to tile units (y down), clipped to the tile plus its buffer."""
    import mapbox_vector_tile

    span = 2.0 * math.pi * WEB_MERCATOR_RADIUS_M / 2.0**z
    x0 = -math.pi * WEB_MERCATOR_RADIUS_M + x * span
    y0 = math.pi * WEB_MERCATOR_RADIUS_M - y * span
    features = []
    for item in items:
        coords = shapely.get_coordinates(item.segment.geom)
        mx, my = _mercator(coords[:, 0], coords[:, 1])
        px = (mx - x0) / span * MVT_EXTENT
        py = (y0 - my) / span * MVT_EXTENT
        line = shapely.clip_by_rect(
            shapely.LineString(np.column_stack([px, py])),
            -MVT_BUFFER,
            -MVT_BUFFER,
            MVT_EXTENT + MVT_BUFFER,
            MVT_EXTENT + MVT_BUFFER,
        )
        line = shapely.set_precision(line, 1.0)
        if line.is_empty or line.length == 0:
            continue
        features.append({"geometry": line, "properties": _tile_props(item)})
    if not features:
        return b""
    return bytes(
        mapbox_vector_tile.encode(
            [{"name": MVT_LAYER, "features": features}],
            default_options={"extents": MVT_EXTENT, "y_coord_down": True},
        )
    )


@router.get(
    "/tiles/{z}/{x}/{y}.mvt",
    response_class=Response,
    responses={
        200: {
            "content": {MVT_MEDIA_TYPE: {}},
            "description": f"Mapbox Vector Tile, layer '{MVT_LAYER}': segment_id, grade_deg, "
            "grade_pct (mean, geometry direction), n_trips, n_devices, length_m; empty when "
            "no published segment is in the tile",
        },
        400: {"description": "z/x/y outside the tile pyramid"},
    },
)
def vector_tile(z: int, x: int, y: int, session: SessionDep, settings: SettingsDep) -> Response:
    """Published segments as a vector tile (Web Mercator, XYZ scheme)."""
    if not 0 <= z <= MAX_ZOOM:
        raise BadRequestError(f"zoom {z} is outside 0..{MAX_ZOOM}")
    n = 1 << z
    if not (0 <= x < n and 0 <= y < n):
        raise BadRequestError(f"tile {z}/{x}/{y} does not exist: x and y must be in 0..{n - 1}")
    box = tile_bbox(z, x, y, buffer=MVT_BUFFER / MVT_EXTENT)
    items: list[PublishedSegment] = []
    after: str | None = None
    while True:
        rows, after = store_segments.published_in_bbox(
            session, box, min_devices=settings.privacy.min_devices, after=after, limit=5000
        )
        items.extend(rows)
        if after is None:
            break
    if session.get_bind().dialect.name == "postgresql":
        data = encode_tile_postgis(session, items, z, x, y)
    else:
        data = encode_tile_python(items, z, x, y)
    return Response(
        content=data,
        media_type=MVT_MEDIA_TYPE,
        headers={"Cache-Control": "public, max-age=60"},
    )
