"""Public reads: segments in a bbox, one segment's profile, the grade at a point."""

from __future__ import annotations

import base64
import binascii
import math
from typing import Annotated, Any

import shapely
from fastapi import APIRouter, Query, Request

from app.api.deps import SessionDep, SettingsDep
from app.api.errors import InvalidParameterError, NotFoundError
from app.api.responses import GeoJSONResponse, nullable_list
from app.api.schemas import GradePublic, SegmentCollection, SegmentFeature
from app.processing.lookup import grade_at, metres_per_degree
from app.store import segments as store_segments
from app.store.segments import BBox, PublishedSegment

router = APIRouter(prefix="/v1", tags=["segments"])


def feature(item: PublishedSegment, *, with_profile: bool) -> dict[str, Any]:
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


def parse_bbox(raw: str, max_area_deg2: float) -> BBox:
    parts = raw.split(",")
    loc: list[str | int] = ["query", "bbox"]
    if len(parts) != 4:
        raise InvalidParameterError(loc, "bbox must be minlon,minlat,maxlon,maxlat")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise InvalidParameterError(loc, "bbox values must be numbers") from None
    if not all(math.isfinite(v) for v in vals):
        raise InvalidParameterError(loc, "bbox values must be finite")
    box = BBox(*vals)
    if not (-180 <= box.min_lon <= box.max_lon <= 180 and -90 <= box.min_lat <= box.max_lat <= 90):
        raise InvalidParameterError(
            loc, "bbox must satisfy -180 <= minlon <= maxlon <= 180, -90 <= minlat <= maxlat <= 90"
        )
    if box.area_deg2 > max_area_deg2:
        raise InvalidParameterError(
            loc, f"bbox covers {box.area_deg2:.4g} square degrees; at most {max_area_deg2:g}"
        )
    return box


def _encode_cursor(segment_id: str) -> str:
    return base64.urlsafe_b64encode(segment_id.encode("utf-8")).decode("ascii").rstrip("=")


def _decode_cursor(cursor: str) -> str:
    try:
        return base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4)).decode("utf-8")
    except (binascii.Error, UnicodeDecodeError, ValueError):
        raise InvalidParameterError(["query", "cursor"], "invalid cursor") from None


@router.get(
    "/segments",
    response_model=SegmentCollection,
    response_class=GeoJSONResponse,
    responses={422: {"description": "Bad bbox, cursor or limit"}},
)
def list_segments(
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
    bbox: Annotated[str, Query(description="minlon,minlat,maxlon,maxlat (WGS84)")],
    profile: Annotated[bool, Query(description="Include each segment's full profile")] = False,
    limit: Annotated[int | None, Query(ge=1, description="Page size")] = None,
    cursor: Annotated[str | None, Query(description="next_cursor of the previous page")] = None,
) -> GeoJSONResponse:
    """Published segments intersecting the bbox (GeoJSON), paged by segment_id."""
    box = parse_bbox(bbox, settings.api.max_bbox_deg2)
    page = settings.api.page_size if limit is None else limit
    if page > settings.api.max_page_size:
        raise InvalidParameterError(
            ["query", "limit"], f"limit must be <= {settings.api.max_page_size}"
        )
    after = None if cursor is None else _decode_cursor(cursor)
    rows, next_id = store_segments.published_in_bbox(
        session, box, min_devices=settings.privacy.min_devices, after=after, limit=page
    )
    links = [{"rel": "self", "href": str(request.url)}]
    next_cursor = None if next_id is None else _encode_cursor(next_id)
    if next_cursor is not None:
        links.append(
            {"rel": "next", "href": str(request.url.include_query_params(cursor=next_cursor))}
        )
    return GeoJSONResponse(
        {
            "type": "FeatureCollection",
            "features": [feature(r, with_profile=profile) for r in rows],
            "numberReturned": len(rows),
            "next_cursor": next_cursor,
            "links": links,
        }
    )


@router.get(
    "/segments/{segment_id}",
    response_model=SegmentFeature,
    response_class=GeoJSONResponse,
    responses={404: {"description": "Unknown segment, or no published estimate yet"}},
)
def get_segment(segment_id: str, session: SessionDep, settings: SettingsDep) -> GeoJSONResponse:
    """One segment with its profile (grade, per-bin spread and observation count)."""
    item = store_segments.get_published(session, segment_id, settings.privacy.min_devices)
    if item is None:
        raise NotFoundError(f"no published estimate for segment {segment_id!r}")
    return GeoJSONResponse(feature(item, with_profile=True))


@router.get(
    "/grade",
    response_model=GradePublic,
    responses={404: {"description": "No published segment near the point"}},
)
def get_grade(
    session: SessionDep,
    settings: SettingsDep,
    lat: Annotated[float, Query(ge=-90, le=90)],
    lon: Annotated[float, Query(ge=-180, le=180)],
    bearing: Annotated[
        float | None, Query(ge=0, le=360, description="Direction of travel, deg from north")
    ] = None,
) -> GradePublic:
    """The grade at a point for a direction of travel (positive = uphill that way)."""
    radius = settings.api.grade_search_radius_m
    mx, my = metres_per_degree(lat)
    candidates = store_segments.published_near(
        session, lon, lat, radius / mx, radius / my, min_devices=settings.privacy.min_devices
    )
    answer = grade_at(candidates, lon, lat, bearing, radius)
    if answer is None:
        raise NotFoundError(f"no published segment within {radius:g} m of the point")
    return GradePublic(**answer.__dict__)
