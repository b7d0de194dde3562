"""Road segments, their dirty flags, the aggregation's inputs and the published estimates."""

from __future__ import annotations

import functools
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Literal, Protocol, cast

import numpy as np
import shapely
from sqlalchemy import Table, bindparam, case, delete, func, insert, select, text, update
from sqlalchemy.orm import Session

from app.estimation.products import PassProduct, SegmentEstimate, grade_summary
from app.store import features
from app.store.bbox import BBox, bbox_filter
from app.store.codec import decode_f32, encode_f32
from app.store.models import (
    PassRow,
    RoadImportRow,
    SegmentEstimateRow,
    SegmentFeatureRow,
    SegmentRow,
    TripResultRow,
    TripRow,
    TripStatus,
)
from app.store.trips import row_to_pass


class SegmentLike(Protocol):
    """What the store needs of a road network segment (app.roads.Segment fits)."""

    @property
    def segment_id(self) -> str: ...
    @property
    def road_id(self) -> str: ...
    @property
    def coords_lonlat(self) -> np.ndarray: ...
    @property
    def length_m(self) -> float: ...
    @property
    def oneway(self) -> int: ...
    @property
    def properties(self) -> dict[str, Any]: ...


# --- network -------------------------------------------------------------------------------


def add_import(
    session: Session, source_format: str, n_features: int, n_segments: int, now: datetime
) -> RoadImportRow:
    row = RoadImportRow(
        source_format=source_format,
        n_features=n_features,
        n_segments=n_segments,
        n_new=0,
        created_at=now,
    )
    session.add(row)
    session.flush()
    return row


def upsert_segments(
    session: Session, segments: Iterable[SegmentLike], road_import: RoadImportRow, now: datetime
) -> tuple[int, int]:
    """Insert new segments and update the geometry of known ones (ids are stable).

    A segment whose geometry changed is marked dirty: its passes are re-aggregated (matching
    against the new geometry happens when its trips are reprocessed). Returns (new, updated).
    """
    items = list(segments)
    existing: dict[str, SegmentRow] = {}
    ids = [s.segment_id for s in items]
    for chunk_start in range(0, len(ids), 500):
        chunk = ids[chunk_start : chunk_start + 500]
        for found in session.scalars(select(SegmentRow).where(SegmentRow.segment_id.in_(chunk))):
            existing[found.segment_id] = found
    n_new = n_updated = 0
    changed: list[str] = []  # known segments whose published feature changes
    for seg in items:
        coords = np.asarray(seg.coords_lonlat, dtype=np.float64)
        geom = shapely.LineString(coords)
        lon_min, lat_min = coords.min(axis=0)
        lon_max, lat_max = coords.max(axis=0)
        row = existing.get(seg.segment_id)
        if row is None:
            row = SegmentRow(
                segment_id=seg.segment_id,
                dirty=False,
                dirty_gen=0,
                clean_gen=0,
            )
            session.add(row)
            n_new += 1
        else:
            if not shapely.equals_exact(row.geom, geom, 1e-9):
                row.dirty = True
                row.dirty_gen = row.dirty_gen + 1
            if not (
                row.road_id == str(seg.road_id)
                and row.length_m == float(seg.length_m)
                and shapely.equals_exact(row.geom, geom, 0.0)
            ):
                changed.append(seg.segment_id)
            n_updated += 1
        row.road_id = str(seg.road_id)
        row.length_m = float(seg.length_m)
        row.oneway = int(seg.oneway)
        row.properties = dict(seg.properties or {})
        row.geom = geom
        row.min_lon, row.min_lat = float(lon_min), float(lat_min)
        row.max_lon, row.max_lat = float(lon_max), float(lat_max)
        row.import_id = road_import.import_id
        row.updated_at = now
    road_import.n_new = n_new
    session.flush()
    features.refresh(session, changed, now)
    return n_new, n_updated


def network_revision(session: Session) -> int | None:
    """Changes whenever a road network is imported (the in-memory network cache key)."""
    value = session.scalar(select(func.max(RoadImportRow.import_id)))
    return None if value is None else int(value)


def network_rows(
    session: Session,
) -> Iterator[tuple[str, str, np.ndarray, int, dict[str, Any]]]:
    """(segment_id, road_id, coords_lonlat (n, 2), oneway, properties) for every segment."""
    stmt = select(
        SegmentRow.segment_id,
        SegmentRow.road_id,
        SegmentRow.geom,
        SegmentRow.oneway,
        SegmentRow.properties,
    ).order_by(SegmentRow.segment_id)
    for seg_id, road_id, geom, oneway, props in session.execute(stmt):
        yield seg_id, road_id, shapely.get_coordinates(geom), int(oneway), dict(props or {})


def get(session: Session, segment_id: str) -> SegmentRow | None:
    return session.get(SegmentRow, segment_id)


def count(session: Session) -> int:
    return int(session.scalar(select(func.count()).select_from(SegmentRow)) or 0)


def existing_ids(session: Session, segment_ids: Sequence[str]) -> list[str]:
    found: list[str] = []
    ids = list(dict.fromkeys(segment_ids))
    for start in range(0, len(ids), 500):
        chunk = ids[start : start + 500]
        found.extend(
            session.scalars(select(SegmentRow.segment_id).where(SegmentRow.segment_id.in_(chunk)))
        )
    return sorted(found)


def all_ids(session: Session) -> list[str]:
    return list(session.scalars(select(SegmentRow.segment_id).order_by(SegmentRow.segment_id)))


# --- dirty flags and locks -----------------------------------------------------------------


def mark_dirty(session: Session, segment_ids: Iterable[str]) -> None:
    ids = sorted(set(segment_ids))
    for start in range(0, len(ids), 500):
        session.execute(
            update(SegmentRow)
            .where(SegmentRow.segment_id.in_(ids[start : start + 500]))
            .values(dirty=True, dirty_gen=SegmentRow.dirty_gen + 1)
            .execution_options(synchronize_session=False)
        )


def dirty_ids(session: Session, limit: int | None = None) -> list[str]:
    stmt = select(SegmentRow.segment_id).where(SegmentRow.dirty.is_(True))
    stmt = stmt.order_by(SegmentRow.segment_id)
    if limit is not None:
        stmt = stmt.limit(limit)
    return list(session.scalars(stmt))


def count_dirty(session: Session) -> int:
    stmt = select(func.count()).select_from(SegmentRow).where(SegmentRow.dirty.is_(True))
    return int(session.scalar(stmt) or 0)


def clear_dirty(session: Session, segment_id: str, generation: int) -> None:
    """Record that the estimate reflects `generation`; newer changes keep the segment dirty."""
    session.execute(
        update(SegmentRow)
        .where(SegmentRow.segment_id == segment_id)
        .values(
            clean_gen=generation,
            dirty=case((SegmentRow.dirty_gen > generation, True), else_=False),
        )
        .execution_options(synchronize_session=False)
    )


def try_lock_segment(session: Session, segment_id: str) -> bool:
    """Take the segment's aggregation lock for the current transaction, without waiting.

    PostgreSQL: a transaction-level advisory lock (released at commit or rollback, and when a
    killed worker's connection drops). SQLite: the write session's BEGIN IMMEDIATE already makes
    this transaction the only writer, so there is nothing more to take.
    """
    bind = session.get_bind()
    if bind.dialect.name != "postgresql":
        return True
    got = session.scalar(
        text("SELECT pg_try_advisory_xact_lock(hashtextextended(:key, 0))"),
        {"key": _lock_key(segment_id)},
    )
    return bool(got)


def _lock_key(segment_id: str) -> str:
    """The text whose hash is the segment's advisory lock key (PostgreSQL)."""
    return f"roadgrade.segment:{segment_id}"


# --- one segment's aggregation: light statements (app.processing.aggregation.aggregate_one) --

_PASS = PassRow.__table__
_SEGMENTS = cast(Table, SegmentRow.__table__)
_ESTIMATES = cast(Table, SegmentEstimateRow.__table__)
_FEATURES = cast(Table, SegmentFeatureRow.__table__)


@dataclass(frozen=True)
class AggregationTarget:
    """The columns of a segment its aggregation uses, read with its lock taken.

    `dirty_gen` is the generation the aggregation reflects (`settle`); `segment_id`,
    `road_id`, `length_m` and `geom` go into the cached features (`features.store_written`).
    """

    segment_id: str
    road_id: str
    length_m: float
    geom: shapely.LineString
    dirty: bool
    dirty_gen: int
    clean_gen: int

    def feature_columns(self) -> dict[str, Any]:
        return {
            "segment_id": self.segment_id,
            "road_id": self.road_id,
            "length_m": self.length_m,
            "geom": self.geom,
        }


@functools.cache
def _target_statement(postgres: bool) -> Any:
    columns = (
        _SEGMENTS.c.segment_id,
        _SEGMENTS.c.road_id,
        _SEGMENTS.c.length_m,
        _SEGMENTS.c.geom,
        _SEGMENTS.c.dirty,
        _SEGMENTS.c.dirty_gen,
        _SEGMENTS.c.clean_gen,
    )
    stmt = select(*columns).where(_SEGMENTS.c.segment_id == bindparam("segment_id"))
    if postgres:
        # evaluated for the segment's row only: an unknown segment takes no lock
        lock = func.pg_try_advisory_xact_lock(func.hashtextextended(bindparam("lock_key"), 0))
        stmt = stmt.add_columns(lock.label("locked"))
    return stmt


def lock_for_aggregation(
    session: Session, segment_id: str
) -> AggregationTarget | Literal["missing", "locked"]:
    """The segment's `AggregationTarget` with its aggregation lock taken for the current
    transaction, in one statement (`get` then `try_lock_segment`, without the ORM row):
    "missing" for an unknown segment, "locked" when another transaction holds its lock (the
    same PostgreSQL advisory lock as `try_lock_segment`; on SQLite the write transaction's
    BEGIN IMMEDIATE is the lock)."""
    postgres = session.get_bind().dialect.name == "postgresql"
    params = {"segment_id": segment_id}
    if postgres:
        params["lock_key"] = _lock_key(segment_id)
    row = session.execute(_target_statement(postgres), params).first()
    if row is None:
        return "missing"
    if postgres and not row.locked:
        return "locked"
    return AggregationTarget(
        segment_id=row.segment_id,
        road_id=row.road_id,
        length_m=row.length_m,
        geom=row.geom,
        dirty=bool(row.dirty),
        dirty_gen=int(row.dirty_gen),
        clean_gen=int(row.clean_gen),
    )


@dataclass(frozen=True)
class StoredEstimateState:
    """What aggregation needs of a stored estimate: its input digest, and whether its cached
    features are fresh (built for that digest) or missing."""

    input_digest: str
    feature_digest: str | None  # the cached features' digest; None when there are none

    @property
    def features_fresh(self) -> bool:
        return self.feature_digest == self.input_digest


@functools.cache
def _estimate_state_statement() -> Any:
    return (
        select(_ESTIMATES.c.input_digest, _FEATURES.c.input_digest.label("feature_digest"))
        .select_from(
            _ESTIMATES.outerjoin(_FEATURES, _FEATURES.c.segment_id == _ESTIMATES.c.segment_id)
        )
        .where(_ESTIMATES.c.segment_id == bindparam("segment_id"))
    )


def estimate_state(session: Session, segment_id: str) -> StoredEstimateState | None:
    """The segment's stored estimate's digest and its features' (one statement), or None
    without an estimate: `get_estimate` and `features.refresh_stale`'s check together."""
    row = session.execute(_estimate_state_statement(), {"segment_id": segment_id}).first()
    if row is None:
        return None
    return StoredEstimateState(row.input_digest, row.feature_digest)


def estimate_values(
    est: SegmentEstimate, *, n_devices: int, version: str, digest: str, now: datetime
) -> dict[str, Any]:
    """The estimate's stored columns, as `save_estimate` sets them."""
    grade_blob = encode_f32(est.grade_deg)
    # the summary of the profile as stored (float32), which is what readers decode
    mean_grade_deg, max_grade_deg = grade_summary(decode_f32(grade_blob))
    return {
        "segment_id": est.segment_id,
        "algorithm_version": version,
        "method": est.method,
        "length_m": float(est.length_m),
        "step_m": float(est.step_m),
        "grade_deg": grade_blob,
        "spread_deg": encode_f32(est.spread_deg),
        "n_obs": encode_f32(est.n_obs),
        "anchors_deg": encode_f32(est.anchors_deg),
        "n_trips": int(est.n_trips),
        "n_sources": int(est.n_sources),
        "n_devices": int(n_devices),
        "coverage": float(est.coverage),
        "mean_grade_deg": mean_grade_deg,
        "max_grade_deg": max_grade_deg,
        "source_weights": {str(k): float(v) for k, v in est.source_weights.items()},
        "input_digest": digest,
        "updated_at": now,
    }


def write_estimate(
    session: Session,
    target: AggregationTarget,
    est: SegmentEstimate,
    *,
    stored: StoredEstimateState | None,
    n_devices: int,
    version: str,
    digest: str,
    now: datetime,
) -> None:
    """Store the estimate and its cached features (`save_estimate`'s rows, the same bytes) in
    two statements: an UPDATE when `stored` says the estimate exists (read under the
    segment's lock, so it still does), else an INSERT, the same statements as the ORM's flush
    (the same map_lines triggers fire); then the features, serialised from the values written
    instead of being read back, inserted or replaced in one statement."""
    values = estimate_values(est, n_devices=n_devices, version=version, digest=digest, now=now)
    if stored is None:
        session.execute(insert(_ESTIMATES), values)
    else:
        session.execute(_update_estimate_statement(), {f"new_{k}": v for k, v in values.items()})
    features.store_written(session, target.feature_columns(), values, now)


@functools.cache
def _update_estimate_statement() -> Any:
    """UPDATE of every column of one estimate, built once (bound: `new_<column>`)."""
    key = _ESTIMATES.c.segment_id
    return (
        update(_ESTIMATES)
        .where(key == bindparam(f"new_{key.name}", type_=key.type))
        .values({c: bindparam(f"new_{c.name}", type_=c.type) for c in _ESTIMATES.c if c is not key})
    )


def settle(session: Session, target: AggregationTarget) -> None:
    """`clear_dirty` at the target's generation, skipped when the segment was clean at that
    generation when its lock was taken: the UPDATE would write what is there (a pass written
    since then has set `dirty` itself, and a newer generation keeps it set)."""
    if target.dirty or target.clean_gen != target.dirty_gen:
        clear_dirty(session, target.segment_id, target.dirty_gen)


# --- aggregation inputs --------------------------------------------------------------------


@dataclass(frozen=True)
class AggregationInput:
    passes: list[PassProduct]  # empty when read without arrays
    offsets_deg: dict[str, float]  # trip_id -> the trip's offset
    devices: set[str]  # registered devices behind the passes
    pass_ids: list[int]
    pass_offsets_deg: list[float]


def aggregation_input(
    session: Session, segment_id: str, version: str, *, with_arrays: bool = True
) -> AggregationInput:
    """The segment's passes of processed trips for `version`, with the trips' offsets.

    `with_arrays=False` reads only ids and offsets (enough for the input digest, cheap).
    """
    # plain Core rows (no ORM hydration): `row_to_pass` reads a Row's columns by name
    cols: tuple[Any, ...] = (
        tuple(_PASS.c) if with_arrays else (PassRow.id, PassRow.trip_id, PassRow.offset_deg)
    )
    stmt = (
        select(
            *cols,
            TripResultRow.offset_deg.label("trip_offset_deg"),
            TripRow.device_id.label("trip_device_id"),
        )
        .join(
            TripResultRow,
            (TripResultRow.trip_id == PassRow.trip_id)
            & (TripResultRow.algorithm_version == PassRow.algorithm_version),
        )
        .join(TripRow, TripRow.trip_id == PassRow.trip_id)
        .where(
            PassRow.segment_id == segment_id,
            PassRow.algorithm_version == version,
            TripResultRow.status == TripStatus.PROCESSED,
        )
        .order_by(PassRow.id)
    )
    passes: list[PassProduct] = []
    offsets: dict[str, float] = {}
    devices: set[str] = set()
    ids: list[int] = []
    pass_offsets: list[float] = []
    for row in session.execute(stmt):
        trip_offset, device_id = row[-2], row[-1]
        if with_arrays:
            passes.append(row_to_pass(row))
            pass_id, trip_id, pass_offset = row.id, row.trip_id, row.offset_deg
        else:
            pass_id, trip_id, pass_offset = row[0], row[1], row[2]
        offsets[trip_id] = float(trip_offset)
        devices.add(device_id)
        ids.append(int(pass_id))
        pass_offsets.append(float(pass_offset))
    return AggregationInput(passes, offsets, devices, ids, pass_offsets)


def get_estimate(session: Session, segment_id: str) -> SegmentEstimateRow | None:
    return session.get(SegmentEstimateRow, segment_id)


def save_estimate(
    session: Session,
    est: SegmentEstimate,
    *,
    n_devices: int,
    version: str,
    digest: str,
    now: datetime,
) -> None:
    row = session.get(SegmentEstimateRow, est.segment_id)
    if row is None:
        row = SegmentEstimateRow(segment_id=est.segment_id)
        session.add(row)
    row.algorithm_version = version
    row.method = est.method
    row.length_m = float(est.length_m)
    row.step_m = float(est.step_m)
    row.grade_deg = encode_f32(est.grade_deg)
    row.spread_deg = encode_f32(est.spread_deg)
    row.n_obs = encode_f32(est.n_obs)
    row.anchors_deg = encode_f32(est.anchors_deg)
    row.n_trips = int(est.n_trips)
    row.n_sources = int(est.n_sources)
    row.n_devices = int(n_devices)
    row.coverage = float(est.coverage)
    # the summary of the profile as stored (float32), which is what readers decode
    row.mean_grade_deg, row.max_grade_deg = grade_summary(decode_f32(row.grade_deg))
    row.source_weights = {str(k): float(v) for k, v in est.source_weights.items()}
    row.input_digest = digest
    row.updated_at = now
    session.flush()
    features.refresh(session, [est.segment_id], now)


def delete_estimate(session: Session, segment_id: str) -> None:
    features.discard(session, [segment_id])
    session.execute(delete(SegmentEstimateRow).where(SegmentEstimateRow.segment_id == segment_id))


def set_estimate_digest(session: Session, segment_id: str, digest: str) -> None:
    session.execute(
        update(SegmentEstimateRow)
        .where(SegmentEstimateRow.segment_id == segment_id)
        .values(input_digest=digest)
        .execution_options(synchronize_session=False)
    )
    features.set_digest(session, segment_id, digest)


# --- published reads ----------------------------------------------------------------------


@dataclass(frozen=True)
class PublishedSegment:
    segment: SegmentRow
    estimate: SegmentEstimateRow

    def arrays(self) -> dict[str, np.ndarray]:
        e = self.estimate
        return {
            "grade_deg": decode_f32(e.grade_deg),
            "spread_deg": decode_f32(e.spread_deg),
            "n_obs": decode_f32(e.n_obs),
        }


def _published(min_devices: int) -> Any:
    return (
        select(SegmentRow, SegmentEstimateRow)
        .join(SegmentEstimateRow, SegmentEstimateRow.segment_id == SegmentRow.segment_id)
        .where(SegmentEstimateRow.n_devices >= min_devices)
    )


def get_published(session: Session, segment_id: str, min_devices: int) -> PublishedSegment | None:
    row = session.execute(
        _published(min_devices).where(SegmentRow.segment_id == segment_id)
    ).one_or_none()
    return None if row is None else PublishedSegment(row[0], row[1])


def published_in_bbox(
    session: Session,
    bbox: BBox,
    *,
    min_devices: int,
    after: str | None,
    limit: int,
) -> tuple[list[PublishedSegment], str | None]:
    """One page of published segments intersecting `bbox`, in segment_id order.

    Returns the page and the cursor of the next page (None on the last page). On SQLite the
    SQL filter is the bounding-box overlap; the exact line/box test is done here so that both
    databases answer the same.
    """
    stmt = bbox_filter(session, _published(min_devices), bbox)
    if after is not None:
        stmt = stmt.where(SegmentRow.segment_id > after)
    stmt = stmt.order_by(SegmentRow.segment_id).limit(limit + 1)
    rows = [PublishedSegment(s, e) for s, e in session.execute(stmt)]
    more = len(rows) > limit
    rows = rows[:limit]
    next_cursor = rows[-1].segment.segment_id if more and rows else None
    if session.get_bind().dialect.name != "postgresql":
        box = shapely.box(bbox.min_lon, bbox.min_lat, bbox.max_lon, bbox.max_lat)
        rows = [r for r in rows if shapely.intersects(r.segment.geom, box)]
    return rows, next_cursor


def published_by_ids(
    session: Session, segment_ids: Sequence[str], *, min_devices: int
) -> list[PublishedSegment]:
    """The published ones of `segment_ids`."""
    found: list[PublishedSegment] = []
    ids = sorted(set(segment_ids))
    for start in range(0, len(ids), 500):
        stmt = _published(min_devices).where(SegmentRow.segment_id.in_(ids[start : start + 500]))
        found.extend(PublishedSegment(s, e) for s, e in session.execute(stmt))
    return found


def estimate_counts(session: Session, min_devices: int) -> tuple[int, int]:
    """(segments with an estimate, of which published), from one statement (one snapshot)."""
    published = func.coalesce(
        func.sum(case((SegmentEstimateRow.n_devices >= min_devices, 1), else_=0)), 0
    )
    total, n_published = session.execute(
        select(func.count(), published).select_from(SegmentEstimateRow)
    ).one()
    return int(total), int(n_published)
