"""Public exports of the published grades: GeoJSON and CSV downloads, OSM tags, vector tiles.

HTTP only: what is published and how it is encoded is app.processing.exports's.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Response
from fastapi.responses import StreamingResponse

from app.api.deps import DatabaseDep, SessionDep, SettingsDep
from app.api.errors import NotFoundError
from app.api.params import DownloadBBoxDep
from app.api.responses import FastJSONResponse
from app.processing import exports
from app.store import segments as store_segments
from app.store import tiles as store_tiles

router = APIRouter(prefix="/v1", tags=["exports"])

MVT_MEDIA_TYPE = "application/vnd.mapbox-vector-tile"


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
            "description": f"Mapbox Vector Tile, layer '{store_tiles.LAYER}': segment_id, "
            "grade_deg, grade_pct (mean, geometry direction), n_trips, n_devices, length_m; "
            "empty when no published segment is in the tile",
        },
        400: {"description": "z/x/y outside the tile pyramid"},
    },
)
def vector_tile(z: int, x: int, y: int, session: SessionDep, settings: SettingsDep) -> Response:
    """Published segments as a vector tile (Web Mercator, XYZ scheme)."""
    data = exports.vector_tile(session, z, x, y, min_devices=settings.privacy.min_devices)
    return Response(
        content=data, media_type=MVT_MEDIA_TYPE, headers={"Cache-Control": "public, max-age=60"}
    )
