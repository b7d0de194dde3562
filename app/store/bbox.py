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


def bbox_clauses(
    postgres: bool, min_lon: Any, min_lat: Any, max_lon: Any, max_lat: Any
) -> list[Any]:
    """The WHERE clauses of the segments meeting the box (numbers or bound parameters).

    PostGIS tests the line itself; SQLite only the bounding boxes' overlap, so its callers
    test the line against the box in Python (both databases then answer the same).
    """
    if postgres:
        envelope = func.ST_MakeEnvelope(min_lon, min_lat, max_lon, max_lat, SRID_WGS84)
        # `&&` is answered by the GiST index; ST_Intersects then checks the line itself.
        return [_SEG.geom.op("&&")(envelope), func.ST_Intersects(_SEG.geom, envelope)]
    return [
        _SEG.max_lon >= min_lon,
        _SEG.min_lon <= max_lon,
        _SEG.max_lat >= min_lat,
        _SEG.min_lat <= max_lat,
    ]


def bbox_filter(session: Session, stmt: Any, bbox: BBox) -> Any:
    """`stmt` (which selects from segments) restricted to the segments meeting `bbox`
    (`bbox_clauses`)."""
    postgres = session.get_bind().dialect.name == "postgresql"
    return stmt.where(
        *bbox_clauses(postgres, bbox.min_lon, bbox.min_lat, bbox.max_lon, bbox.max_lat)
    )
