"""Published features as bytes: the `/v1/segments` read model and its cache.

A published segment is served as the contract's GeoJSON Feature (section 4). Serialising one
costs a zlib decode and a float formatting per profile bin, so each estimate's two features
(with and without the profile) are serialised once, when the estimate is written, into
`segment_features`, and reads send those bytes. A cached feature is used only while its
`input_digest` equals the estimate's; otherwise (a database migrated while an aggregation ran,
a road import that has not refreshed it yet) the read serialises the columns itself, which
gives the same bytes.

Reads here select only the columns they send, as plain Core statements (no ORM rows).
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Hashable, Iterable, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, ClassVar, cast

import numpy as np
import orjson
import shapely
from sqlalchemy import (
    Float,
    Integer,
    Table,
    and_,
    bindparam,
    delete,
    func,
    insert,
    select,
    update,
)
from sqlalchemy.orm import Session

from app.store.bbox import BBox, bbox_clauses
from app.store.codec import decode_f32
from app.store.models import SegmentEstimateRow, SegmentFeatureRow, SegmentRow
from app.store.types import utcnow

# orjson options of every JSON response body of the API (app.api.responses)
JSON_OPTIONS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_UTC_Z

_SEG = SegmentRow.__table__.c
_EST = SegmentEstimateRow.__table__.c
_FEAT = SegmentFeatureRow.__table__.c
_FEATURES = cast(Table, SegmentFeatureRow.__table__)
_CHUNK = 500

# The Feature's properties in the contract's order, each with the column it is read from and
# the decimals it is rounded to (None: as stored).
_PROPERTIES: tuple[tuple[str, Any, int | None], ...] = (
    ("segment_id", _SEG.segment_id, None),
    ("road_id", _SEG.road_id, None),
    ("length_m", _SEG.length_m, 3),
    ("n_trips", _EST.n_trips, None),
    ("n_devices", _EST.n_devices, None),
    ("n_sources", _EST.n_sources, None),
    ("coverage", _EST.coverage, 4),
    ("method", _EST.method, None),
    ("algorithm_version", _EST.algorithm_version, None),
    ("updated_at", _EST.updated_at, None),
)
# The profile's arrays, each with the decimals of its JSON numbers.
_PROFILE: tuple[tuple[str, Any, int], ...] = (
    ("grade_deg", _EST.grade_deg, 3),
    ("spread_deg", _EST.spread_deg, 3),
    ("n_obs", _EST.n_obs, 1),
)
_SOURCE_COLUMNS = (
    *(column for _, column, _ in _PROPERTIES),
    _SEG.geom,
    _EST.step_m,
    *(column for _, column, _ in _PROFILE),
    _EST.input_digest,
)


def etag_of(body: bytes) -> str:
    """A strong HTTP entity tag of `body` (quoted, 32 hex digits)."""
    return '"' + hashlib.blake2b(body, digest_size=16).hexdigest() + '"'


@dataclass(frozen=True)
class FeatureBytes:
    """One published segment's Feature, serialised, with its entity tag."""

    segment_id: str
    body: bytes
    etag: str


@dataclass(frozen=True)
class JoinedPage:
    """A page of Features joined for the FeatureCollection: their bodies separated by commas,
    their ETags by newlines, how many, and the cursor of the next page.

    `rendered`: responses built from this page by its reader, by what else they depend on
    (the API's request URL), kept with the page so that they go when it goes (a memo's page
    is rendered once, not per read); at most `MAX_RENDERED` of them (one: a page is read
    under one URL but by accident).
    """

    MAX_RENDERED: ClassVar[int] = 1

    bodies: bytes
    etags: str
    count: int
    next_cursor: str | None
    rendered: dict[Hashable, tuple[bytes, str]] = field(
        default_factory=dict, compare=False, repr=False
    )

    @classmethod
    def of(cls, items: Sequence[FeatureBytes], next_cursor: str | None) -> JoinedPage:
        return cls(
            b",".join(f.body for f in items),
            "\n".join(f.etag for f in items),
            len(items),
            next_cursor,
        )


@dataclass(frozen=True)
class _Built:
    segment_id: str
    input_digest: str
    plain: bytes
    with_profile: bytes

    def pick(self, with_profile: bool) -> FeatureBytes:
        body = self.with_profile if with_profile else self.plain
        return FeatureBytes(self.segment_id, body, etag_of(body))


def _rounded(value: Any, decimals: int | None) -> Any:
    return value if decimals is None else round(value, decimals)


def _profile_array(blob: bytes | None, decimals: int) -> np.ndarray:
    # orjson writes NaN as null, as the contract's "null where there is no estimate" wants
    return np.round(decode_f32(blob).astype(np.float64), decimals)


def _build(row: Sequence[Any]) -> _Built:
    """Both Features of one row of `_SOURCE_COLUMNS`."""
    n_props = len(_PROPERTIES)
    props = {
        name: _rounded(value, decimals)
        for (name, _, decimals), value in zip(_PROPERTIES, row[:n_props], strict=True)
    }
    geom, step_m = row[n_props], row[n_props + 1]
    blobs = row[n_props + 2 : n_props + 2 + len(_PROFILE)]
    feature = {
        "type": "Feature",
        "id": props["segment_id"],
        "geometry": {"type": "LineString", "coordinates": shapely.get_coordinates(geom)},
        "properties": props,
    }
    plain = orjson.dumps(feature, option=JSON_OPTIONS)
    props["profile"] = {"step_m": step_m} | {
        name: _profile_array(blob, decimals)
        for (name, _, decimals), blob in zip(_PROFILE, blobs, strict=True)
    }
    return _Built(props["segment_id"], row[-1], plain, orjson.dumps(feature, option=JSON_OPTIONS))


def _build_from_columns(session: Session, segment_ids: Sequence[str]) -> dict[str, _Built]:
    built: dict[str, _Built] = {}
    for start in range(0, len(segment_ids), _CHUNK):
        stmt = (
            select(*_SOURCE_COLUMNS)
            .join_from(SegmentRow.__table__, SegmentEstimateRow.__table__)
            .where(_SEG.segment_id.in_(segment_ids[start : start + _CHUNK]))
        )
        for row in session.execute(stmt):
            item = _build(row)
            built[item.segment_id] = item
    return built


# --- the cache's writers (aggregation, road imports, the migration) ---------------------------


def refresh(session: Session, segment_ids: Iterable[str], now: datetime | None = None) -> int:
    """Serialise again the features of those of `segment_ids` that have an estimate (the
    others lose theirs). Returns how many were written. Never commits."""
    ids = sorted(set(segment_ids))
    built = _build_from_columns(session, ids)
    stamp = utcnow() if now is None else now
    discard(session, ids)
    rows = [
        {
            "segment_id": b.segment_id,
            "input_digest": b.input_digest,
            "feature_json": b.plain,
            "etag": etag_of(b.plain),
            "profile_feature_json": b.with_profile,
            "profile_etag": etag_of(b.with_profile),
            "built_at": stamp,
        }
        for b in built.values()
    ]
    if rows:
        session.execute(insert(_FEATURES), rows)
    return len(rows)


def _upsert_statement(dialect_name: str) -> Any:
    """INSERT of one cached feature that replaces the segment's row if it has one (one
    statement instead of `refresh`'s delete and insert)."""
    from sqlalchemy.dialects import postgresql, sqlite

    stmt: Any = (postgresql.insert if dialect_name == "postgresql" else sqlite.insert)(_FEATURES)
    replaced = {c.name: stmt.excluded[c.name] for c in _FEATURES.c if c.name != "segment_id"}
    return stmt.on_conflict_do_update(index_elements=[_FEAT.segment_id], set_=replaced)


_UPSERTS = {name: _upsert_statement(name) for name in ("postgresql", "sqlite")}


def store_written(
    session: Session,
    segment: dict[str, Any],
    estimate: dict[str, Any],
    now: datetime,
) -> None:
    """Serialise the features of an estimate this transaction has just written, from the
    values it wrote instead of reading them back, and store them (insert or replace).

    `segment` holds the segment's columns as read (`segment_id`, `road_id`, `length_m`,
    `geom`), `estimate` the estimate's columns as bound to the INSERT or UPDATE. Every column
    a feature shows round-trips exactly (strings, integers, float64, bytes, microsecond UTC
    times), so the bytes are those `refresh` would build from the stored row; the row is
    assembled in `_SOURCE_COLUMNS`' order and serialised by the same `_build`."""
    row = [
        (segment if column.table is SegmentRow.__table__ else estimate)[column.name]
        for column in _SOURCE_COLUMNS
    ]
    built = _build(row)
    values = {
        "segment_id": built.segment_id,
        "input_digest": built.input_digest,
        "feature_json": built.plain,
        "etag": etag_of(built.plain),
        "profile_feature_json": built.with_profile,
        "profile_etag": etag_of(built.with_profile),
        "built_at": now,
    }
    session.execute(_UPSERTS[session.get_bind().dialect.name], values)


def discard(session: Session, segment_ids: Sequence[str]) -> None:
    """Forget the cached features of `segment_ids` (their estimates are going)."""
    for start in range(0, len(segment_ids), _CHUNK):
        chunk = segment_ids[start : start + _CHUNK]
        session.execute(delete(_FEATURES).where(_FEAT.segment_id.in_(chunk)))


def refresh_stale(session: Session, segment_ids: Sequence[str]) -> int:
    """`refresh` those of `segment_ids` whose estimate has no fresh cached feature."""
    stale: list[str] = []
    for start in range(0, len(segment_ids), _CHUNK):
        stmt = (
            _published_bytes(False)
            .where(_SEG.segment_id.in_(segment_ids[start : start + _CHUNK]))
            .where(_FEAT.segment_id.is_(None))
        )
        stale.extend(row[0] for row in session.execute(stmt))
    return refresh(session, stale) if stale else 0


def set_digest(session: Session, segment_id: str, digest: str) -> None:
    """The estimate's digest changed but not its content: the cached feature stays valid."""
    session.execute(
        update(_FEATURES).where(_FEAT.segment_id == segment_id).values(input_digest=digest)
    )


# --- published reads ------------------------------------------------------------------------


def _published_bytes(with_profile: bool, *extra: Any) -> Any:
    """Published segments with their cached body and etag (NULL when missing or stale)."""
    body = _FEAT.profile_feature_json if with_profile else _FEAT.feature_json
    etag = _FEAT.profile_etag if with_profile else _FEAT.etag
    fresh = and_(_FEAT.segment_id == _EST.segment_id, _FEAT.input_digest == _EST.input_digest)
    return (
        select(_SEG.segment_id, body, etag, *extra)
        .join_from(SegmentRow.__table__, SegmentEstimateRow.__table__)
        .outerjoin(_FEATURES, fresh)
    )


def complete_rows(session: Session, rows: Sequence[Any], with_profile: bool) -> list[FeatureBytes]:
    """FeatureBytes of (segment_id, body, etag) rows, serialising those without a body."""
    missing = [r[0] for r in rows if r[1] is None]
    built = _build_from_columns(session, missing) if missing else {}
    out: list[FeatureBytes] = []
    for segment_id, body, etag, *_ in rows:
        if body is not None:
            out.append(FeatureBytes(segment_id, bytes(body), etag))
        elif segment_id in built:  # else its estimate went between the two statements
            out.append(built[segment_id].pick(with_profile))
    return out


def published_feature(
    session: Session, segment_id: str, *, min_devices: int, with_profile: bool = True
) -> FeatureBytes | None:
    """The Feature of one published segment, or None (unknown, or not published)."""
    params = {"segment_id": segment_id, "min_devices": min_devices}
    rows = session.execute(one_statement(with_profile), params).all()
    found = complete_rows(session, rows, with_profile)
    return found[0] if found else None


# The read statements are built once, with bound parameters: building a select and its cache
# key costs more than PostgreSQL takes to answer it.


@functools.cache
def one_statement(with_profile: bool) -> Any:
    return _published_bytes(with_profile).where(
        _SEG.segment_id == bindparam("segment_id"), _EST.n_devices >= bindparam("min_devices")
    )


@functools.cache
def page_statement(with_profile: bool, postgres: bool, paged: bool) -> Any:
    box = (bindparam(name, type_=Float()) for name in _BBOX_PARAMS)
    stmt = _published_bytes(with_profile, *(() if postgres else (_SEG.geom,)))
    stmt = stmt.where(_EST.n_devices >= bindparam("min_devices"), *bbox_clauses(postgres, *box))
    if paged:
        stmt = stmt.where(_SEG.segment_id > bindparam("after"))
    return stmt.order_by(_SEG.segment_id).limit(bindparam("limit", type_=Integer()))


_BBOX_PARAMS = ("min_lon", "min_lat", "max_lon", "max_lat")


@functools.cache
def joined_page_statement(with_profile: bool, paged: bool) -> Any:
    """PostgreSQL: `page_statement`'s page joined by the server into one row (row count,
    bodies missing from the cache, the last id of the page, bodies joined by commas, ETags by
    newlines), so that a page is one value to send instead of a row per Feature. Bound:
    `page_statement`'s parameters and `page_size` (its `limit` is `page_size` + 1)."""
    from sqlalchemy import LargeBinary, String, literal
    from sqlalchemy.dialects.postgresql import aggregate_order_by

    page = page_statement(with_profile, True, paged).subquery()
    segment_id, body, etag = list(page.c)[:3]
    rn = func.row_number().over(order_by=segment_id).label("rn")
    numbered = select(segment_id.label("segment_id"), body.label("body"), etag.label("etag"), rn)
    n = numbered.subquery()
    size = bindparam("page_size", type_=Integer())
    in_page = n.c.rn <= size
    return select(
        func.count(),
        func.count().filter(and_(in_page, n.c.body.is_(None))),
        func.max(n.c.segment_id).filter(n.c.rn == size),
        func.string_agg(n.c.body, aggregate_order_by(literal(b",", LargeBinary()), n.c.rn)).filter(
            in_page
        ),
        func.string_agg(n.c.etag, aggregate_order_by(literal("\n", String()), n.c.rn)).filter(
            in_page
        ),
    )


def bbox_statement(
    session: Session,
    bbox: BBox,
    min_devices: int,
    after: str | None,
    limit: int,
    with_profile: bool,
) -> tuple[Any, dict[str, Any]]:
    """The one statement of a bbox page and its parameters: (segment_id, body, etag[, geom on
    SQLite]) of up to `limit` + 1 published segments after `after` (the extra row tells that a
    next page exists)."""
    postgres = session.get_bind().dialect.name == "postgresql"
    params = bbox_parameters(bbox, min_devices, after, limit)
    return page_statement(with_profile, postgres, after is not None), params


def bbox_parameters(bbox: BBox, min_devices: int, after: str | None, limit: int) -> dict[str, Any]:
    """The bound values of `page_statement` (one row more than `limit`: see `split_page`)."""
    params: dict[str, Any] = {name: getattr(bbox, name) for name in _BBOX_PARAMS}
    params.update(min_devices=min_devices, after=after, limit=limit + 1)
    return params


def split_page(rows: Sequence[Any], limit: int) -> tuple[list[Any], str | None]:
    """The page's rows and the cursor of the next page (the last row's segment_id when the
    statement found more than `limit` rows, else None)."""
    more = len(rows) > limit
    page = list(rows[:limit])
    return page, (page[-1][0] if more and page else None)


def published_features_in_bbox(
    session: Session,
    bbox: BBox,
    *,
    min_devices: int,
    after: str | None,
    limit: int,
    with_profile: bool,
) -> tuple[list[FeatureBytes], str | None]:
    """One page of published Features intersecting `bbox`, in segment_id order, and the
    cursor of the next page: the same page as `segments.published_in_bbox`."""
    exact_here = session.get_bind().dialect.name != "postgresql"
    stmt, params = bbox_statement(session, bbox, min_devices, after, limit, with_profile)
    rows, next_cursor = split_page(session.execute(stmt, params).all(), limit)
    if exact_here:
        # the SQL filter was the bounding boxes' overlap; the line itself is tested here
        box = shapely.box(bbox.min_lon, bbox.min_lat, bbox.max_lon, bbox.max_lat)
        rows = [r for r in rows if shapely.intersects(r[3], box)]
    return complete_rows(session, rows, with_profile), next_cursor
