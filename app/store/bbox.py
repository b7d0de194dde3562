"""The bounding box of the public reads and its SQL filter on the segments table."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sqlalchemy import func
from sqlalchemy.orm import Session

from app.store.models import SegmentRow
from app.store.types import SRID_WGS84

_SEG = SegmentRow.__table__.c


@dataclass(frozen=True)
class BBox:
    min_lon: float
    min_lat: float
    max_lon: float
    max_lat: float

    @property
    def area_deg2(self) -> float:
        return (self.max_lon - self.min_lon) * (self.max_lat - self.min_lat)


def bbox_filter(session: Session, stmt: Any, bbox: BBox) -> Any:
    """`stmt` (which selects from segments) restricted to the segments meeting `bbox`.

    PostGIS tests the line itself; SQLite only the bounding boxes' overlap, so its callers
    test the line against the box in Python (both databases then answer the same).
    """
    if session.get_bind().dialect.name == "postgresql":
        envelope = func.ST_MakeEnvelope(
            bbox.min_lon, bbox.min_lat, bbox.max_lon, bbox.max_lat, SRID_WGS84
        )
        # `&&` is answered by the GiST index; ST_Intersects then checks the line itself.
        return stmt.where(_SEG.geom.op("&&")(envelope), func.ST_Intersects(_SEG.geom, envelope))
    return stmt.where(
        _SEG.max_lon >= bbox.min_lon,
        _SEG.min_lon <= bbox.max_lon,
        _SEG.max_lat >= bbox.min_lat,
        _SEG.min_lat <= bbox.max_lat,
    )
