"""OGC API - Features at `/ogc`: the published segments for GIS clients (QGIS, GDAL's OAPIF).

HTTP only: the documents are app.processing.ogc's, the reads app.store.published's. Links are
absolute, from the request's base URL (uvicorn's --proxy-headers makes it the public one).
Invalid parameters are 400, as the standard asks (not FastAPI's 422).
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query, Request

from app.api.deps import DatabaseDep, SessionDep, SettingsDep
from app.api.errors import BadRequestError, InvalidParameterError, NotFoundError
from app.api.params import BBOX_FORMAT, parse_bbox
from app.api.responses import FastJSONResponse, GeoJSONResponse
from app.processing import ogc
from app.store import published as store_published
from app.store.segments import BBox

router = APIRouter(prefix="/ogc", tags=["ogc api - features"])

MAX_LIMIT = 10_000
DEFAULT_LIMIT = 1_000


def _base_url(request: Request) -> str:
    return str(request.base_url).rstrip("/") + router.prefix


async def _ogc_bbox(
    bbox: Annotated[str | None, Query(description=f"{BBOX_FORMAT}; default: everything")] = None,
) -> BBox | None:
    if bbox is None:
        return None
    parts = bbox.split(",")
    if len(parts) == 6:  # minlon,minlat,minz,maxlon,maxlat,maxz: heights are not filtered on
        bbox = ",".join(parts[:2] + parts[3:5])
    try:
        return parse_bbox(bbox, max_area_deg2=math.inf)
    except InvalidParameterError as exc:
        raise BadRequestError(exc.detail) from None


OgcBBoxDep = Annotated[BBox | None, Depends(_ogc_bbox)]
NO_COLLECTION: dict[int | str, dict[str, Any]] = {404: {"description": "No such collection"}}


def _document(media_type: str, *required: str) -> dict[int | str, dict[str, Any]]:
    """The 200 response of a route answering a JSON object (the keys it always has)."""
    schema: dict[str, Any] = {"type": "object", "required": list(required)}
    return {200: {"content": {media_type: {"schema": schema}}}}


ProfileQuery = Annotated[bool, Query(description="Include each segment's grade profile")]


@router.get("", response_class=FastJSONResponse, include_in_schema=False)
@router.get(
    "/",
    response_class=FastJSONResponse,
    summary="Landing page",
    responses=_document(ogc.JSON, "links"),
)
def landing(request: Request) -> FastJSONResponse:
    """Links to the API definition, the conformance classes and the collections."""
    openapi_url = str(request.base_url).rstrip("/") + (request.app.openapi_url or "")
    return FastJSONResponse(ogc.landing_page(_base_url(request), openapi_url))


@router.get(
    "/conformance", response_class=FastJSONResponse, responses=_document(ogc.JSON, "conformsTo")
)
def conformance() -> FastJSONResponse:
    """The conformance classes implemented (Core, GeoJSON, OpenAPI 3.0)."""
    return FastJSONResponse(ogc.conformance())


@router.get(
    "/collections",
    response_class=FastJSONResponse,
    responses=_document(ogc.JSON, "links", "collections"),
)
def collections(request: Request, session: SessionDep, settings: SettingsDep) -> FastJSONResponse:
    """The one collection, ``segments``, with the extent of what is published."""
    extent = store_published.extent(session, min_devices=settings.privacy.min_devices)
    return FastJSONResponse(ogc.collections(_base_url(request), extent))


def _known(collection_id: str) -> None:
    if collection_id != ogc.COLLECTION_ID:
        raise NotFoundError(f"no collection {collection_id!r}; the one collection is 'segments'")


@router.get(
    "/collections/{collection_id}",
    response_class=FastJSONResponse,
    responses={**_document(ogc.JSON, "id", "links"), **NO_COLLECTION},
)
def collection(
    collection_id: str, request: Request, session: SessionDep, settings: SettingsDep
) -> FastJSONResponse:
    """The ``segments`` collection's description."""
    _known(collection_id)
    extent = store_published.extent(session, min_devices=settings.privacy.min_devices)
    return FastJSONResponse(ogc.collection(_base_url(request), extent))


@router.get(
    "/collections/{collection_id}/schema",
    response_class=FastJSONResponse,
    responses={**_document("application/schema+json", "properties"), **NO_COLLECTION},
)
def collection_schema(collection_id: str) -> FastJSONResponse:
    """JSON Schema of the collection's features."""
    _known(collection_id)
    return FastJSONResponse(ogc.schema(), media_type="application/schema+json")


@router.get(
    "/collections/{collection_id}/items",
    response_class=GeoJSONResponse,
    responses={
        **_document(ogc.GEOJSON, "type", "features", "numberReturned", "links"),
        **NO_COLLECTION,
        400: {"description": "Bad bbox"},
    },
)
def items(
    collection_id: str,
    request: Request,
    db: DatabaseDep,
    settings: SettingsDep,
    bbox: OgcBBoxDep,
    limit: Annotated[
        int, Query(ge=1, description=f"Features per page (at most {MAX_LIMIT}; more is clamped)")
    ] = DEFAULT_LIMIT,
    offset: Annotated[int, Query(ge=0, description="Features skipped (segment id order)")] = 0,
    after: Annotated[
        str | None, Query(description="Only segments whose id sorts after this (next links)")
    ] = None,
    profile: ProfileQuery = False,
) -> GeoJSONResponse:
    """Published segments, a page at a time, with numberMatched, numberReturned and links."""
    _known(collection_id)
    query = ogc.ItemsQuery(
        bbox=bbox, limit=min(limit, MAX_LIMIT), offset=offset, profile=profile, after=after
    )
    # no transaction: a cursor page is one statement, and numberMatched's count is a
    # statement of its own under READ COMMITTED anyway (one round trip, not three)
    with db.reading() as session:
        doc = ogc.items(
            session, _base_url(request), query, min_devices=settings.privacy.min_devices
        )
    return GeoJSONResponse(doc)


@router.get(
    "/collections/{collection_id}/items/{feature_id}",
    response_class=GeoJSONResponse,
    responses={
        **_document(ogc.GEOJSON, "type", "id", "geometry", "properties"),
        404: {"description": "No such collection or published segment"},
    },
)
def item(
    collection_id: str,
    feature_id: str,
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
    profile: ProfileQuery = True,
) -> GeoJSONResponse:
    """One published segment, with its profile unless ``profile=false``."""
    _known(collection_id)
    doc = ogc.item(
        session,
        _base_url(request),
        feature_id,
        min_devices=settings.privacy.min_devices,
        profile=profile,
    )
    if doc is None:
        raise NotFoundError(f"no published segment {feature_id!r}")
    return GeoJSONResponse(doc)
