"""Published segments as map clients read them: counts, offset pages and extents.

What the OGC API - Features collection and the TileJSON need, read as plain columns (no ORM
rows, no profile unless asked): a page of 10,000 features stays cheap. "Published" is what
every public read means: an estimate with at least `min_devices` distinct devices. No device
or trip id is read here.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import numpy as np
import shapely
from sqlalchemy import Integer, Select, String, bindparam, func, select
from sqlalchemy.orm import Session

from app.store.codec import decode_f32
from app.store.models import SegmentEstimateRow, SegmentRow
from app.store.segments import BBox
from app.store.types import SRID_WGS84

_E, _S = SegmentEstimateRow, SegmentRow
_SUMMARY_COLUMNS = (
    _S.segment_id,
    _S.road_id,
    _S.length_m,
    _S.geom,
    _E.n_trips,
    _E.n_devices,
    _E.coverage,
    _E.mean_grade_deg,
    _E.max_grade_deg,
    _E.spread_deg,
    _E.updated_at,
)
_PROFILE_COLUMNS = (_E.step_m, _E.grade_deg, _E.n_obs)


@dataclass(frozen=True)
class Profile:
    """A published profile: element i at i * step_m along the geometry, NaN where unknown."""

    step_m: float
    grade_deg: np.ndarray
    spread_deg: np.ndarray
    n_obs: np.ndarray


@dataclass(frozen=True)
class SegmentSummary:
    """One published segment without device or trip ids. `spread_median_deg` is the median
    between-trip spread of the known bins (the estimate's confidence), None when none is."""

    segment_id: str
    road_id: str
    length_m: float
    geom: shapely.LineString
    n_trips: int
    n_devices: int
    coverage: float
    mean_grade_deg: float | None
    max_grade_deg: float | None
    spread_median_deg: float | None
    updated_at: datetime
    profile: Profile | None


def _median_deg(values: np.ndarray) -> float | None:
    """The median of the finite values (degrees), None when there is none: the same number
    as ``np.median`` (float32 arithmetic for the mean of the two middle values), without its
    per-call overhead, which showed on every page of 10 features GDAL asks for."""
    known = np.sort(values[np.isfinite(values)])
    n = known.size
    if n == 0:
        return None
    middle = n // 2
    if n % 2:
        return float(known[middle])
    return float((known[middle - 1] + known[middle]) / np.float32(2))


def _summary(row: Any, with_profile: bool) -> SegmentSummary:
    spread = decode_f32(row.spread_deg)
    profile = None
    if with_profile:
        profile = Profile(
            float(row.step_m), decode_f32(row.grade_deg), spread, decode_f32(row.n_obs)
        )
    return SegmentSummary(
        segment_id=row.segment_id,
        road_id=row.road_id,
        length_m=float(row.length_m),
        geom=row.geom,
        n_trips=int(row.n_trips),
        n_devices=int(row.n_devices),
        coverage=float(row.coverage),
        mean_grade_deg=row.mean_grade_deg,
        max_grade_deg=row.max_grade_deg,
        spread_median_deg=_median_deg(spread),
        updated_at=row.updated_at,
        profile=profile,
    )


def _select_columns(with_profile: bool) -> Select[Any]:
    columns = _SUMMARY_COLUMNS + (_PROFILE_COLUMNS if with_profile else ())
    return select(*columns).join(_E, _E.segment_id == _S.segment_id)


def _select(min_devices: int, with_profile: bool) -> Select[Any]:
    return _select_columns(with_profile).where(_E.n_devices >= min_devices)


def _in_bbox(session: Session, stmt: Select[Any], bbox: BBox | None) -> Select[Any]:
    """`stmt` restricted to segments whose line intersects `bbox` (on SQLite: whose bounding
    box overlaps it; `_exact` then tests the line)."""
    if bbox is None:
        return stmt
    if session.get_bind().dialect.name == "postgresql":
        env = func.ST_MakeEnvelope(
            bbox.min_lon, bbox.min_lat, bbox.max_lon, bbox.max_lat, SRID_WGS84
        )
        return stmt.where(_S.geom.op("&&")(env), func.ST_Intersects(_S.geom, env))
    return stmt.where(
        _S.max_lon >= bbox.min_lon,
        _S.min_lon <= bbox.max_lon,
        _S.max_lat >= bbox.min_lat,
        _S.min_lat <= bbox.max_lat,
    )


def _needs_exact_test(session: Session, bbox: BBox | None) -> bool:
    return bbox is not None and session.get_bind().dialect.name != "postgresql"


def _exact_ids(session: Session, bbox: BBox, min_devices: int) -> list[str]:
    """SQLite: the ids (in order) of published segments whose line intersects `bbox`."""
    box = shapely.box(bbox.min_lon, bbox.min_lat, bbox.max_lon, bbox.max_lat)
    stmt = _in_bbox(
        session,
        select(_S.segment_id, _S.geom)
        .join(_E, _E.segment_id == _S.segment_id)
        .where(_E.n_devices >= min_devices),
        bbox,
    ).order_by(_S.segment_id)
    return [seg_id for seg_id, geom in session.execute(stmt) if shapely.intersects(geom, box)]


def count(session: Session, *, min_devices: int, bbox: BBox | None = None) -> int:
    """How many published segments intersect `bbox` (all of them when None)."""
    if bbox is None:  # an estimate always has its segment (foreign key, on delete cascade)
        stmt = select(func.count()).select_from(_E).where(_E.n_devices >= min_devices)
        return int(session.scalar(stmt) or 0)
    if _needs_exact_test(session, bbox):
        return len(_exact_ids(session, bbox, min_devices))
    stmt = _in_bbox(
        session,
        select(func.count())
        .select_from(_S)
        .join(_E, _E.segment_id == _S.segment_id)
        .where(_E.n_devices >= min_devices),
        bbox,
    )
    return int(session.scalar(stmt) or 0)


@functools.cache
def _cursor_page(with_profile: bool) -> Select[Any]:
    """The statement of a page without bbox after a keyset cursor (what a long read asks
    for every page), built once: parameters `min_devices`, `after`, `offset`, `limit`."""
    after = bindparam("after", type_=String())
    return (
        _select_columns(with_profile)
        .where(_E.n_devices >= bindparam("min_devices", type_=Integer()))
        # on both keys of the join, so that both primary-key scans start at the cursor (with
        # the segments' key alone, PostgreSQL's merge join read every estimate before it)
        .where(_S.segment_id > after, _E.segment_id > after)
        .order_by(_S.segment_id)
        .offset(bindparam("offset", type_=Integer()))
        .limit(bindparam("limit", type_=Integer()))
    )


def page(
    session: Session,
    *,
    min_devices: int,
    bbox: BBox | None,
    after: str | None = None,
    offset: int = 0,
    limit: int,
    with_profile: bool,
) -> list[SegmentSummary]:
    """Published segments intersecting `bbox`, in segment_id order: `limit` of them, from
    `offset` among those whose id sorts after `after` (a keyset cursor: the next page of a
    long read costs what the first does, where an offset rescans what it skips)."""
    if _needs_exact_test(session, bbox):
        assert bbox is not None
        ids = [i for i in _exact_ids(session, bbox, min_devices) if after is None or i > after]
        chosen = ids[offset : offset + limit]
        return by_ids(session, chosen, min_devices=min_devices, with_profile=with_profile)
    if after is not None and bbox is None:
        params = {"min_devices": min_devices, "after": after, "offset": offset, "limit": limit}
        rows = session.execute(_cursor_page(with_profile), params)
        return [_summary(row, with_profile) for row in rows]
    stmt = _select(min_devices, with_profile).order_by(_S.segment_id)
    if after is not None:
        stmt = stmt.where(_S.segment_id > after, _E.segment_id > after)
    stmt = _in_bbox(session, stmt, bbox).offset(offset).limit(limit)
    return [_summary(row, with_profile) for row in session.execute(stmt)]


def by_ids(
    session: Session, segment_ids: Sequence[str], *, min_devices: int, with_profile: bool
) -> list[SegmentSummary]:
    """The published ones of `segment_ids`, in segment_id order."""
    found: list[SegmentSummary] = []
    for start in range(0, len(segment_ids), 500):
        chunk = list(segment_ids[start : start + 500])
        stmt = _select(min_devices, with_profile).where(_S.segment_id.in_(chunk))
        found.extend(_summary(row, with_profile) for row in session.execute(stmt))
    return sorted(found, key=lambda s: s.segment_id)


def one(
    session: Session, segment_id: str, *, min_devices: int, with_profile: bool
) -> SegmentSummary | None:
    """One published segment, or None (unknown, or below `min_devices`)."""
    found = by_ids(session, [segment_id], min_devices=min_devices, with_profile=with_profile)
    return found[0] if found else None


def extent(session: Session, *, min_devices: int | None) -> BBox | None:
    """The lon/lat bounds of the published segments (of every segment of the network when
    `min_devices` is None); None when there is none."""
    stmt = select(
        func.min(_S.min_lon), func.min(_S.min_lat), func.max(_S.max_lon), func.max(_S.max_lat)
    ).select_from(_S)
    if min_devices is not None:
        stmt = stmt.join(_E, _E.segment_id == _S.segment_id).where(_E.n_devices >= min_devices)
    row = session.execute(stmt).one()
    if row[0] is None:
        return None
    return BBox(*(float(v) for v in row))
