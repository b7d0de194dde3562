"""Public reads: segments in a bbox, one segment's profile, the grade at a point."""

from __future__ import annotations

import base64
import binascii
from typing import Annotated

from fastapi import APIRouter, Query, Request, Response

from app.api.deps import ContextDep, SessionDep, SettingsDep, reads_of, settings_of
from app.api.errors import InvalidParameterError, NotFoundError
from app.api.params import PageQuery
from app.api.responses import (
    GeoJSONResponse,
    conditional_response,
    feature_collection,
    request_url_key,
)
from app.api.schemas import GradePublic, SegmentCollection, SegmentFeature
from app.processing.lookup import grade_at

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
    responses={
        304: {"description": "Not modified: the If-None-Match header names the page's ETag"},
        422: {"description": "Bad bbox, cursor or limit"},
    },
    openapi_extra=PageQuery.OPENAPI,
)
async def list_segments(request: Request) -> Response:
    """Published segments intersecting the bbox (GeoJSON), paged by segment_id."""
    # app state and the query read directly, not as dependencies and parameters: solving
    # them costs more than an answer from memory (`PageQuery` validates as FastAPI did)
    settings = settings_of(request)
    query = PageQuery(request, settings.api.max_bbox_deg2)
    bbox, profile, limit, cursor = query.bbox, query.profile, query.limit, query.cursor
    page = settings.api.page_size if limit is None else limit
    if page > settings.api.max_page_size:
        raise InvalidParameterError(
            ["query", "limit"], f"limit must be <= {settings.api.max_page_size}"
        )
    after = None if cursor is None else _decode_cursor(cursor)
    found = await reads_of(request).page(
        bbox,
        min_devices=settings.privacy.min_devices,
        after=after,
        limit=page,
        with_profile=profile,
    )
    # the collection depends on the page and the request's URL (its links) only: a page the
    # memo keeps is rendered once per URL
    url_key = request_url_key(request)
    rendered = found.rendered.get(url_key)
    if rendered is None:
        links = [{"rel": "self", "href": str(request.url)}]
        next_cursor = None if found.next_cursor is None else _encode_cursor(found.next_cursor)
        if next_cursor is not None:
            links.append(
                {"rel": "next", "href": str(request.url.include_query_params(cursor=next_cursor))}
            )
        rendered = feature_collection(
            found, numberReturned=found.count, next_cursor=next_cursor, links=links
        )
        if len(found.rendered) < found.MAX_RENDERED:
            found.rendered[url_key] = rendered
    body, etag = rendered
    return conditional_response(
        request,
        body,
        etag,
        media_type=GeoJSONResponse.media_type,
        max_age_s=settings.api.read_max_age_s,
    )


@router.get(
    "/segments/{segment_id}",
    response_model=SegmentFeature,
    response_class=GeoJSONResponse,
    responses={
        304: {"description": "Not modified: the If-None-Match header names the segment's ETag"},
        404: {"description": "Unknown segment, or no published estimate yet"},
    },
)
async def get_segment(request: Request, segment_id: str) -> Response:
    """One segment with its profile (grade, per-bin spread and observation count)."""
    settings = settings_of(request)
    feature = await reads_of(request).feature(segment_id, min_devices=settings.privacy.min_devices)
    if feature is None:
        raise NotFoundError(f"no published estimate for segment {segment_id!r}")
    return conditional_response(
        request,
        feature.body,
        feature.etag,
        media_type=GeoJSONResponse.media_type,
        max_age_s=settings.api.read_max_age_s,
    )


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
