"""Public exports of the published grades: GeoJSON and CSV downloads, OSM tags, vector tiles
with their TileJSON, a MapLibre style and its sprite.

HTTP only: what is published and how it is encoded is app.processing.exports's and
app.processing.maps's. Tiles, TileJSON and style carry a strong ETag (a hash of the body) and
answer a matching If-None-Match with 304.
"""

from __future__ import annotations

import hashlib
from typing import Annotated, Any

import orjson
from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import StreamingResponse

from app.api.deps import DatabaseDep, SessionDep, SettingsDep
from app.api.errors import NotFoundError
from app.api.params import DownloadBBoxDep
from app.api.responses import FastJSONResponse
from app.processing import exports, maps
from app.store import published as store_published
from app.store import segments as store_segments
from app.store import tiles as store_tiles

router = APIRouter(prefix="/v1", tags=["exports"])

MVT_MEDIA_TYPE = "application/vnd.mapbox-vector-tile"
CACHE_CONTROL = "public, max-age=60"
SPRITES = {
    f"{maps.ARROW_ICON}{suffix}.{ext}": (ratio, ext)
    for suffix, ratio in (("", 1), ("@2x", 2))
    for ext in ("json", "png")
}


def _cached(request: Request, body: bytes, media_type: str) -> Response:
    """`body` with a strong ETag and Cache-Control; 304 without a body when the client's
    If-None-Match already names it."""
    etag = '"' + hashlib.blake2b(body, digest_size=16).hexdigest() + '"'
    headers = {"ETag": etag, "Cache-Control": CACHE_CONTROL}
    wanted = request.headers.get("if-none-match", "")
    if etag in (t.strip().removeprefix("W/") for t in wanted.split(",")) or wanted == "*":
        return Response(status_code=304, headers=headers)
    return Response(content=body, media_type=media_type, headers=headers)


def _json_cached(request: Request, doc: dict[str, Any]) -> Response:
    return _cached(request, orjson.dumps(doc), "application/json")


def _root_url(request: Request) -> str:
    return str(request.base_url).rstrip("/")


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
    bbox: DownloadBBoxDep,
    profile: Annotated[bool, Query(description="Include each segment's profile")] = True,
) -> StreamingResponse:
    """Every published segment (or those in `bbox`) as one GeoJSON download."""
    return StreamingResponse(
        exports.geojson_chunks(db, settings.privacy.min_devices, bbox, with_profile=profile),
        media_type="application/geo+json",
        headers={"Content-Disposition": 'attachment; filename="roadgrade-segments.geojson"'},
    )


@router.get(
    "/segments.csv",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {"text/csv": {}},
            "description": "One row per profile point: " + ", ".join(exports.CSV_COLUMNS),
        }
    },
)
def export_csv(db: DatabaseDep, settings: SettingsDep, bbox: DownloadBBoxDep) -> StreamingResponse:
    """All published profiles, one row per point; an unknown grade is an empty cell."""
    return StreamingResponse(
        exports.csv_chunks(db, settings.privacy.min_devices, bbox),
        media_type="text/csv; charset=utf-8",
        headers={"Content-Disposition": 'attachment; filename="roadgrade-profiles.csv"'},
    )


@router.get("/segments/{segment_id}/osm", responses={404: {"description": "Not published"}})
def segment_osm(segment_id: str, session: SessionDep, settings: SettingsDep) -> FastJSONResponse:
    """OSM tags for the segment's stretch of its way: ``incline`` in percent, positive uphill
    in the way's direction. For roads imported from OSM (road_id ``w<way id>``) the answer
    names the way and the stretch's vertices in it (the way may need splitting there)."""
    item = store_segments.get_published(session, segment_id, settings.privacy.min_devices)
    if item is None:
        raise NotFoundError(f"no published estimate for segment {segment_id!r}")
    return FastJSONResponse(exports.osm_tags(item))


@router.get(
    "/tiles/{z}/{x}/{y}.mvt",
    response_class=Response,
    responses={
        200: {
            "content": {MVT_MEDIA_TYPE: {}},
            "description": f"Mapbox Vector Tile, layer '{store_tiles.LAYER}': "
            + ", ".join(store_tiles.PROPERTIES)
            + " (mean grade, geometry direction; an unknown grade is left out); layer "
            f"'{store_tiles.ROADS_LAYER}': every segment's line. Empty when no line is in the "
            "tile; each zoom caps the features and simplifies (docs/maps.md)",
        },
        304: {"description": "If-None-Match names the current ETag"},
        400: {"description": "z/x/y outside the tile pyramid"},
    },
)
def vector_tile(
    z: int, x: int, y: int, request: Request, db: DatabaseDep, settings: SettingsDep
) -> Response:
    """The road network and its published segments as a vector tile (Web Mercator, XYZ)."""
    with db.reading() as session:  # one statement: no transaction round trips
        data = exports.vector_tile(session, z, x, y, min_devices=settings.privacy.min_devices)
    return _cached(request, data, MVT_MEDIA_TYPE)


@router.get(
    "/tiles.json", response_class=Response, responses={200: {"content": {"application/json": {}}}}
)
def tilejson(request: Request, session: SessionDep) -> Response:
    """TileJSON 3.0.0 of the vector tiles: URL template, zooms, bounds, center, layers."""
    bounds = store_published.extent(session, min_devices=None)
    return _json_cached(request, maps.tilejson(_root_url(request), bounds))


@router.get(
    "/style.json", response_class=Response, responses={200: {"content": {"application/json": {}}}}
)
def style(request: Request, session: SessionDep, settings: SettingsDep) -> Response:
    """A MapLibre style of the grades: diverging ramp, direction arrows, roads in grey."""
    published = store_published.extent(session, min_devices=settings.privacy.min_devices)
    doc = maps.style(_root_url(request), settings.map.basemap_style_url, published)
    return _json_cached(request, doc)


@router.get("/sprites/{name}", response_class=Response, include_in_schema=False)
def sprite(name: str, request: Request) -> Response:
    """The style's sprite (``arrow.json``/``.png``, ``arrow@2x.json``/``.png``)."""
    if name not in SPRITES:
        raise NotFoundError(f"no sprite {name!r}")
    ratio, ext = SPRITES[name]
    index, png = maps.sprite(ratio)
    if ext == "png":
        return _cached(request, png, "image/png")
    return _json_cached(request, index)
