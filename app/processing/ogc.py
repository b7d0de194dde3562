"""OGC API - Features (Part 1: Core, GeoJSON) documents for the published segments.

One collection, ``segments``: every published segment (the same k-anonymity rule as every
public read, no ids of trips or devices) as a GeoJSON Feature whose ``id`` is the segment id.
The functions here build the documents from what `app.store.published` reads; links are
absolute, built from the `base_url` of the API (``.../ogc``) that the router passes in.

Conformance: the Core, GeoJSON and OpenAPI 3.0 classes of OGC 17-069r4.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any
from urllib.parse import quote, urlencode

import shapely
from sqlalchemy.orm import Session

from app.processing.exports import grade_pct, nullable_list
from app.store import published as store_published
from app.store.published import SegmentSummary
from app.store.segments import BBox

COLLECTION_ID = "segments"
GEOJSON = "application/geo+json"
JSON = "application/json"
OPENAPI = "application/vnd.oai.openapi+json;version=3.0"
CRS84 = "http://www.opengis.net/def/crs/OGC/1.3/CRS84"
CONFORMANCE = (
    "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/core",
    "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/geojson",
    "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/oas30",
)
DESCRIPTION = (
    "Road segments with a published grade estimate (at least the service's k distinct "
    "devices). Grades are in degrees and percent, positive uphill in the direction of the "
    "geometry; `profile=true` adds each segment's grade profile."
)
# The feature properties (all but `profile`), with their JSON Schema types: the collection's
# schema and the docs list the same.
PROPERTY_TYPES = {
    "segment_id": "string",
    "road_id": "string",
    "length_m": "number",
    "mean_grade_deg": "number",
    "mean_grade_pct": "number",
    "max_grade_deg": "number",
    "max_grade_pct": "number",
    "n_trips": "integer",
    "n_devices": "integer",
    "coverage": "number",
    "spread_median_deg": "number",
    "updated_at": "string",
}


@dataclass(frozen=True)
class ItemsQuery:
    """The parameters of an items request: `limit` features in `bbox`, from `offset` among
    those after the cursor `after` (a segment id; the next links carry it)."""

    bbox: BBox | None
    limit: int
    offset: int
    profile: bool
    after: str | None = None


def _link(href: str, rel: str, media_type: str, title: str) -> dict[str, str]:
    return {"href": href, "rel": rel, "type": media_type, "title": title}


def landing_page(base_url: str, openapi_url: str) -> dict[str, Any]:
    """The API's landing page (`/ogc/`)."""
    return {
        "title": "roadgrade: crowd-sourced road grades",
        "description": DESCRIPTION,
        "links": [
            _link(f"{base_url}/", "self", JSON, "this document"),
            _link(openapi_url, "service-desc", OPENAPI, "the API definition"),
            _link(f"{base_url}/conformance", "conformance", JSON, "conformance classes"),
            _link(f"{base_url}/collections", "data", JSON, "the collections"),
        ],
    }


def conformance() -> dict[str, Any]:
    return {"conformsTo": list(CONFORMANCE)}


def _rounded(value: float | None, decimals: int) -> float | None:
    return None if value is None or not math.isfinite(value) else round(value, decimals)


def _pct(deg: float | None) -> float | None:
    return None if deg is None else float(grade_pct(deg))


def collection(base_url: str, extent: BBox | None) -> dict[str, Any]:
    """The ``segments`` collection's description, with the extent of what is published."""
    items = f"{base_url}/collections/{COLLECTION_ID}/items"
    bbox = (
        [-180.0, -90.0, 180.0, 90.0]
        if extent is None
        else [
            extent.min_lon,
            extent.min_lat,
            extent.max_lon,
            extent.max_lat,
        ]
    )
    return {
        "id": COLLECTION_ID,
        "title": "Road segments with a published grade",
        "description": DESCRIPTION,
        "itemType": "feature",
        "crs": [CRS84],
        "extent": {"spatial": {"bbox": [bbox], "crs": CRS84}},
        "links": [
            _link(f"{base_url}/collections/{COLLECTION_ID}", "self", JSON, "this collection"),
            _link(items, "items", GEOJSON, "the segments"),
            _link(
                f"{base_url}/collections/{COLLECTION_ID}/schema",
                "describedby",
                "application/schema+json",
                "the features' properties",
            ),
        ],
    }


def collections(base_url: str, extent: BBox | None) -> dict[str, Any]:
    return {
        "links": [_link(f"{base_url}/collections", "self", JSON, "the collections")],
        "collections": [collection(base_url, extent)],
    }


def schema() -> dict[str, Any]:
    """JSON Schema of one feature (read by GDAL for its field types)."""
    props: dict[str, Any] = {
        name: {"type": kind} for name, kind in PROPERTY_TYPES.items() if name != "updated_at"
    }
    props["updated_at"] = {"type": "string", "format": "date-time"}
    return {
        "$schema": "https://json-schema.org/draft/2019-09/schema",
        "type": "object",
        "title": "segment",
        "properties": {
            "type": {"type": "string", "enum": ["Feature"]},
            "id": {"type": "string"},
            "geometry": {"type": "object"},
            "properties": {"type": "object", "properties": props},
        },
    }


def feature(item: SegmentSummary) -> dict[str, Any]:
    """A published segment as a GeoJSON Feature; the profile when it was read."""
    props: dict[str, Any] = {
        "segment_id": item.segment_id,
        "road_id": item.road_id,
        "length_m": round(item.length_m, 3),
        "mean_grade_deg": _rounded(item.mean_grade_deg, 3),
        "mean_grade_pct": _rounded(_pct(item.mean_grade_deg), 2),
        "max_grade_deg": _rounded(item.max_grade_deg, 3),
        "max_grade_pct": _rounded(_pct(item.max_grade_deg), 2),
        "n_trips": item.n_trips,
        "n_devices": item.n_devices,
        "coverage": round(item.coverage, 4),
        "spread_median_deg": _rounded(item.spread_median_deg, 3),
        "updated_at": item.updated_at,
    }
    if item.profile is not None:
        p = item.profile
        props["profile"] = {
            "step_m": p.step_m,
            "grade_deg": nullable_list(p.grade_deg),
            "spread_deg": nullable_list(p.spread_deg),
            "n_obs": nullable_list(p.n_obs, 1),
        }
    return {
        "type": "Feature",
        "id": item.segment_id,
        "geometry": {"type": "LineString", "coordinates": shapely.get_coordinates(item.geom)},
        "properties": props,
    }


def _items_url(
    items_url: str, query: ItemsQuery, *, offset: int = 0, after: str | None = None
) -> str:
    params: dict[str, Any] = {"limit": query.limit}
    if after is not None:
        params["after"] = after
    if offset:
        params["offset"] = offset
    if query.bbox is not None:
        b = query.bbox
        params["bbox"] = f"{b.min_lon!r},{b.min_lat!r},{b.max_lon!r},{b.max_lat!r}"
    if query.profile:
        params["profile"] = "true"
    return f"{items_url}?{urlencode(params)}"


def items(
    session: Session, base_url: str, query: ItemsQuery, *, min_devices: int
) -> dict[str, Any]:
    """One page of the collection's items, with numberReturned and the self / next (a keyset
    cursor after the page's last id) / prev (offset paging) links. numberMatched (a count of
    the whole selection) is on every page but those reached through a next link's cursor: the
    standard recommends it without requiring it, and a long read (GDAL asks 10 features a
    page) would count the collection again for each of its pages."""
    matched = None
    if query.after is None:
        matched = store_published.count(session, min_devices=min_devices, bbox=query.bbox)
    rows = store_published.page(
        session,
        min_devices=min_devices,
        bbox=query.bbox,
        after=query.after,
        offset=query.offset,
        limit=query.limit + 1,  # one more tells whether a next page exists
        with_profile=query.profile,
    )
    more, rows = len(rows) > query.limit, rows[: query.limit]
    items_url = f"{base_url}/collections/{COLLECTION_ID}/items"
    here = _items_url(items_url, query, offset=query.offset, after=query.after)
    links = [
        _link(here, "self", GEOJSON, "this page"),
        _link(f"{base_url}/collections/{COLLECTION_ID}", "collection", JSON, "the collection"),
    ]
    if more:
        after = rows[-1].segment_id
        links.append(_link(_items_url(items_url, query, after=after), "next", GEOJSON, "next"))
    if query.after is None and query.offset > 0:
        before = max(query.offset - query.limit, 0)
        links.append(_link(_items_url(items_url, query, offset=before), "prev", GEOJSON, "prev"))
    doc: dict[str, Any] = {
        "type": "FeatureCollection",
        "features": [feature(row) for row in rows],
        "numberReturned": len(rows),
        "timeStamp": datetime.now(UTC),
        "links": links,
    }
    if matched is not None:
        doc["numberMatched"] = matched
    return doc


def item(
    session: Session, base_url: str, segment_id: str, *, min_devices: int, profile: bool
) -> dict[str, Any] | None:
    """One published segment as a Feature with its links, or None."""
    found = store_published.one(session, segment_id, min_devices=min_devices, with_profile=profile)
    if found is None:
        return None
    doc = feature(found)
    collection_url = f"{base_url}/collections/{COLLECTION_ID}"
    doc["links"] = [
        _link(
            f"{collection_url}/items/{quote(segment_id, safe='')}", "self", GEOJSON, "this segment"
        ),
        _link(collection_url, "collection", JSON, "the collection"),
    ]
    return doc
