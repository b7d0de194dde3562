"""Road network import: parse an upload with app.roads, split it, upsert the segments."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import orjson

from app.processing.decode import MalformedBodyError, UnsupportedBodyError
from app.store import Database, utcnow
from app.store import segments as store_segments

if TYPE_CHECKING:
    from app.roads import RoadFeature

GEOJSON_MEDIA_TYPES = frozenset({"application/geo+json", "application/json"})
OSM_XML_MEDIA_TYPES = frozenset({"application/osm+xml", "application/xml", "text/xml"})
OSM_PBF_MEDIA_TYPES = frozenset(
    {"application/x-protobuf", "application/vnd.openstreetmap.data+pbf", "application/octet-stream"}
)
ROAD_MEDIA_TYPES = sorted(GEOJSON_MEDIA_TYPES | OSM_XML_MEDIA_TYPES | OSM_PBF_MEDIA_TYPES)


@dataclass(frozen=True)
class RoadImportStats:
    import_id: int
    source_format: str
    n_features: int
    n_segments: int
    n_new: int
    n_updated: int


def road_media_type(content_type: str | None) -> str:
    media = (content_type or "").partition(";")[0].strip().lower()
    if media not in ROAD_MEDIA_TYPES:
        raise UnsupportedBodyError(
            f"Content-Type {media or 'missing'!r} is not a road network; send one of: "
            f"{', '.join(ROAD_MEDIA_TYPES)}"
        )
    return media


def parse_roads(body: bytes, media_type: str) -> tuple[str, list[RoadFeature]]:
    """(source format, RoadFeatures). Raises RoadsError (422) or MalformedBodyError (400)."""
    from app.roads import roads_from_geojson, roads_from_osm_bytes

    if media_type in GEOJSON_MEDIA_TYPES:
        try:
            doc = orjson.loads(body)
        except orjson.JSONDecodeError as exc:
            raise MalformedBodyError(f"body is not valid JSON: {exc}") from None
        return "geojson", roads_from_geojson(doc)
    if media_type in OSM_XML_MEDIA_TYPES:
        return "osm-xml", roads_from_osm_bytes(body, ".osm")
    return "osm-pbf", roads_from_osm_bytes(body, ".osm.pbf")


def import_roads(db: Database, body: bytes, media_type: str) -> RoadImportStats:
    """Parse, split at intersections and store. CPU-bound: call off the event loop."""
    from app.roads import RoadsError, build_network

    source_format, features = parse_roads(body, media_type)
    if not features:
        raise RoadsError("the upload holds no drivable road")
    network = build_network(features)
    now = utcnow()
    with db.unit_of_work() as session:
        record = store_segments.add_import(
            session, source_format, len(features), len(network.segments), now
        )
        n_new, n_updated = store_segments.upsert_segments(session, network.segments, record, now)
        import_id = record.import_id
    return RoadImportStats(
        import_id, source_format, len(features), len(network.segments), n_new, n_updated
    )
