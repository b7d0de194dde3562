"""Public reads: segments in a bbox, one segment's profile, the grade at a point."""

from __future__ import annotations

import base64
import binascii
from typing import Annotated

from fastapi import APIRouter, Query, Request

from app.api.deps import ContextDep, SessionDep, SettingsDep
from app.api.errors import InvalidParameterError, NotFoundError
from app.api.params import BBoxDep
from app.api.responses import GeoJSONResponse
from app.api.schemas import GradePublic, SegmentCollection, SegmentFeature
from app.processing.exports import segment_feature
from app.processing.lookup import grade_at
from app.store import segments as store_segments

router = APIRouter(prefix="/v1", tags=["segments"])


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
    bbox: BBoxDep,
    profile: Annotated[bool, Query(description="Include each segment's full profile")] = False,
    limit: Annotated[int | None, Query(ge=1, description="Page size")] = None,
    cursor: Annotated[str | None, Query(description="next_cursor of the previous page")] = None,
) -> GeoJSONResponse:
    """Published segments intersecting the bbox (GeoJSON), paged by segment_id."""
    page = settings.api.page_size if limit is None else limit
    if page > settings.api.max_page_size:
        raise InvalidParameterError(
            ["query", "limit"], f"limit must be <= {settings.api.max_page_size}"
        )
    after = None if cursor is None else _decode_cursor(cursor)
    rows, next_id = store_segments.published_in_bbox(
        session, bbox, min_devices=settings.privacy.min_devices, after=after, limit=page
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
            "features": [segment_feature(r, with_profile=profile) for r in rows],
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
    return GeoJSONResponse(segment_feature(item, with_profile=True))


@router.get(
    "/grade",
    response_model=GradePublic,
    responses={404: {"description": "No published segment near the point"}},
)
def get_grade(
    session: SessionDep,
    settings: SettingsDep,
    ctx: ContextDep,
    lat: Annotated[float, Query(ge=-90, le=90)],
    lon: Annotated[float, Query(ge=-180, le=180)],
    bearing: Annotated[
        float | None, Query(ge=0, le=360, description="Direction of travel, deg from north")
    ] = None,
) -> GradePublic:
    """The grade at a point for a direction of travel (positive = uphill that way)."""
    radius = settings.api.grade_search_radius_m
    answer = grade_at(
        session,
        ctx.network(),
        lon,
        lat,
        bearing,
        radius_m=radius,
        min_devices=settings.privacy.min_devices,
    )
    if answer is None:
        raise NotFoundError(f"no published segment within {radius:g} m of the point")
    return GradePublic(**answer.__dict__)
