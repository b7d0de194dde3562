"""Column types that behave the same on PostgreSQL/PostGIS and on SQLite."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import shapely
from geoalchemy2 import Geometry, WKBElement
from sqlalchemy import DateTime, LargeBinary
from sqlalchemy.engine import Dialect
from sqlalchemy.types import TypeDecorator, TypeEngine

SRID_WGS84 = 4326


class LineStringType(TypeDecorator[shapely.LineString]):
    """A WGS84 LineString: PostGIS ``geometry(LINESTRING, 4326)`` or WKB bytes on SQLite.

    Python values are shapely LineStrings on both. On PostgreSQL the GeoAlchemy2 type supplies
    ``ST_GeomFromEWKT`` on the way in; the GiST index is created by the migration, which is why
    GeoAlchemy2's own index management is switched off (``spatial_index = False``).
    """

    impl = LargeBinary
    cache_ok = True
    # Read by GeoAlchemy2's DDL listeners, which look through TypeDecorators.
    spatial_index = False
    use_N_D_index = False  # noqa: N815  (GeoAlchemy2 attribute name)

    def load_dialect_impl(self, dialect: Dialect) -> TypeEngine[Any]:
        # GeoAlchemy2's DDL listeners call this with dialect=None.
        if dialect is not None and dialect.name == "postgresql":
            return Geometry("LINESTRING", srid=SRID_WGS84, spatial_index=False)
        return LargeBinary()

    def process_bind_param(self, value: Any, dialect: Dialect) -> Any:
        if value is None:
            return None
        if dialect.name == "postgresql":
            # Extended WKB goes to PostGIS as hex EWKB: exact, where WKT text would round.
            ewkb = shapely.to_wkb(shapely.set_srid(value, SRID_WGS84), include_srid=True)
            return WKBElement(ewkb, srid=SRID_WGS84, extended=True)
        return shapely.to_wkb(value)

    def process_result_value(self, value: Any, dialect: Dialect) -> shapely.LineString | None:
        if value is None:
            return None
        data = value.data if isinstance(value, WKBElement) else value
        geom = shapely.from_wkb(bytes(data))
        assert isinstance(geom, shapely.LineString)
        return geom


class UTCDateTime(TypeDecorator[datetime]):
    """Timezone-aware UTC datetimes; SQLite has no time zones, so naive UTC is stored there."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime given to a UTC column")
        value = value.astimezone(UTC)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


def utcnow() -> datetime:
    return datetime.now(UTC)
