"""Trips, their raw bodies, their processing state and their per-version results."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import Row, delete, func, or_, select, update
from sqlalchemy.orm import Session, undefer

from app.estimation.products import PassProduct
from app.store.codec import decode_f32, encode_f32
from app.store.db import updated_one
from app.store.models import PassRow, TripResultRow, TripRow, TripStatus


def get(session: Session, trip_id: str) -> TripRow | None:
    return session.get(TripRow, trip_id)


def get_with_raw(session: Session, trip_id: str) -> TripRow | None:
    return session.scalars(
        select(TripRow).options(undefer(TripRow.raw_gzip)).where(TripRow.trip_id == trip_id)
    ).one_or_none()


def add(session: Session, row: TripRow) -> None:
    """Insert a new trip; a duplicate trip_id raises IntegrityError at the flush."""
    session.add(row)
    session.flush()


def claim(session: Session, trip_id: str, token: str, now: datetime, lease_until: datetime) -> bool:
    """Take the processing lease of a trip unless another live worker holds it.

    One conditional UPDATE, so two workers racing for the same trip cannot both win.
    """
    return updated_one(
        session,
        update(TripRow)
        .where(
            TripRow.trip_id == trip_id,
            or_(TripRow.lease_until.is_(None), TripRow.lease_until < now),
        )
        .values(
            status=TripStatus.PROCESSING,
            lease_token=token,
            lease_until=lease_until,
            attempts=TripRow.attempts + 1,
            updated_at=now,
        ),
    )


def finish(
    session: Session,
    trip_id: str,
    token: str,
    *,
    status: str,
    reason: str | None,
    summary: dict[str, Any],
    algorithm_version: str,
    now: datetime,
) -> bool:
    """Record the outcome if `token` still holds the lease (else another run took over)."""
    return updated_one(
        session,
        update(TripRow)
        .where(TripRow.trip_id == trip_id, TripRow.lease_token == token)
        .values(
            status=status,
            reason=reason,
            summary=summary,
            algorithm_version=algorithm_version,
            lease_token=None,
            lease_until=None,
            processed_at=now,
            updated_at=now,
        ),
    )


def release(
    session: Session, trip_id: str, token: str, now: datetime, *, reject_reason: str | None
) -> None:
    """Give the lease back after a failure: queued again, or rejected after too many tries."""
    values: dict[str, Any] = {"lease_token": None, "lease_until": None, "updated_at": now}
    if reject_reason is None:
        values["status"] = TripStatus.QUEUED
    else:
        values.update(status=TripStatus.REJECTED, reason=reject_reason, processed_at=now)
    session.execute(
        update(TripRow)
        .where(TripRow.trip_id == trip_id, TripRow.lease_token == token)
        .values(**values)
        .execution_options(synchronize_session=False)
    )


def requeue(session: Session, trip_id: str, now: datetime, *, reset_attempts: bool) -> bool:
    """Mark a trip queued again (operator reprocess); a live lease is left to finish."""
    values: dict[str, Any] = {"status": TripStatus.QUEUED, "updated_at": now, "reason": None}
    if reset_attempts:
        values["attempts"] = 0
    return updated_one(
        session,
        update(TripRow)
        .where(
            TripRow.trip_id == trip_id,
            or_(TripRow.lease_until.is_(None), TripRow.lease_until < now),
        )
        .values(lease_token=None, lease_until=None, **values),
    )


def stale_trip_ids(
    session: Session, now: datetime, queued_before: datetime, limit: int
) -> list[str]:
    """Trips a lost message (queued too long) or a dead worker (expired lease) left behind."""
    stmt = (
        select(TripRow.trip_id)
        .where(
            or_(
                (TripRow.status == TripStatus.QUEUED) & (TripRow.updated_at < queued_before),
                (TripRow.status == TripStatus.PROCESSING)
                & (or_(TripRow.lease_until.is_(None), TripRow.lease_until < now)),
            )
        )
        .order_by(TripRow.updated_at)
        .limit(limit)
    )
    return list(session.scalars(stmt))


def touch_queued(session: Session, trip_ids: Sequence[str], now: datetime) -> None:
    """Reset the sweeper's clock of requeued trips (and drop expired leases)."""
    if not trip_ids:
        return
    session.execute(
        update(TripRow)
        .where(
            TripRow.trip_id.in_(list(trip_ids)),
            or_(TripRow.lease_until.is_(None), TripRow.lease_until < now),
        )
        .values(status=TripStatus.QUEUED, lease_token=None, lease_until=None, updated_at=now)
        .execution_options(synchronize_session=False)
    )


def status_counts(session: Session) -> dict[str, int]:
    rows = session.execute(select(TripRow.status, func.count()).group_by(TripRow.status))
    counts = dict.fromkeys(TripStatus.ALL, 0)
    counts.update({status: int(n) for status, n in rows})
    return counts


def trip_ids(session: Session, *, status: str | None = None) -> list[str]:
    stmt = select(TripRow.trip_id).order_by(TripRow.trip_id)
    if status is not None:
        stmt = stmt.where(TripRow.status == status)
    return list(session.scalars(stmt))


# --- results -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ResultFields:
    status: str
    reason: str | None
    source_id: str
    offset_deg: float
    offset_method: str
    summary: dict[str, Any]


def pass_to_row(p: PassProduct, trip_id: str, version: str, index: int) -> PassRow:
    return PassRow(
        trip_id=trip_id,
        algorithm_version=version,
        pass_index=index,
        segment_id=p.segment_id,
        source_id=p.source_id,
        direction=int(p.direction),
        profile_i0=int(p.profile_i0),
        profile_step_m=float(p.profile_step_m),
        anchor_i0=int(p.anchor_i0),
        anchor_step_m=float(p.anchor_step_m),
        t_start_s=float(p.t_start_s),
        t_end_s=float(p.t_end_s),
        offset_deg=float(p.offset_deg),
        gyro_deg=encode_f32(p.gyro_deg),
        time_s=encode_f32(p.time_s),
        indiv_deg=encode_f32(p.indiv_deg),
        anchor_deg=encode_f32(p.anchor_deg),
        dem_grade_deg=encode_f32(p.dem_grade_deg),
        similarity=encode_f32(p.similarity),
        moving_time_s=None if p.moving_time_s is None else encode_f32(p.moving_time_s),
    )


def row_to_pass(row: PassRow | Row[Any, *tuple[Any, ...]]) -> PassProduct:
    """The pass of a stored row: an ORM `PassRow`, or a Core row of the passes table's
    columns (aggregation reads those, without hydrating ORM objects)."""
    return PassProduct(
        trip_id=row.trip_id,
        source_id=row.source_id,
        segment_id=row.segment_id,
        direction=row.direction,
        profile_i0=row.profile_i0,
        gyro_deg=decode_f32(row.gyro_deg),
        time_s=decode_f32(row.time_s),
        indiv_deg=decode_f32(row.indiv_deg),
        anchor_i0=row.anchor_i0,
        anchor_deg=decode_f32(row.anchor_deg),
        dem_grade_deg=decode_f32(row.dem_grade_deg),
        similarity=decode_f32(row.similarity),
        t_start_s=row.t_start_s,
        t_end_s=row.t_end_s,
        profile_step_m=row.profile_step_m,
        anchor_step_m=row.anchor_step_m,
        offset_deg=row.offset_deg,
        moving_time_s=None if row.moving_time_s is None else decode_f32(row.moving_time_s),
    )


def replace_results(
    session: Session,
    trip_id: str,
    version: str,
    fields: ResultFields,
    passes: Iterable[PassProduct],
    now: datetime,
) -> set[str]:
    """Upsert the trip's result for `version`: the old passes are replaced, never duplicated.

    Returns the segments whose passes changed (old and new), to be marked dirty.
    """
    old_segments = set(
        session.scalars(
            select(PassRow.segment_id).where(
                PassRow.trip_id == trip_id, PassRow.algorithm_version == version
            )
        )
    )
    session.execute(
        delete(PassRow).where(PassRow.trip_id == trip_id, PassRow.algorithm_version == version)
    )
    rows = [pass_to_row(p, trip_id, version, i) for i, p in enumerate(passes)]
    session.add_all(rows)
    result = session.get(TripResultRow, (trip_id, version))
    if result is None:
        result = TripResultRow(trip_id=trip_id, algorithm_version=version)
        session.add(result)
    result.status = fields.status
    result.reason = fields.reason
    result.source_id = fields.source_id
    result.offset_deg = float(fields.offset_deg)
    result.offset_method = fields.offset_method
    result.n_passes = len(rows)
    result.summary = fields.summary
    result.processed_at = now
    session.flush()
    return old_segments | {r.segment_id for r in rows}


def get_result(session: Session, trip_id: str, version: str) -> TripResultRow | None:
    return session.get(TripResultRow, (trip_id, version))


def count_passes(session: Session, trip_id: str, version: str | None = None) -> int:
    stmt = select(func.count()).select_from(PassRow).where(PassRow.trip_id == trip_id)
    if version is not None:
        stmt = stmt.where(PassRow.algorithm_version == version)
    return int(session.scalar(stmt) or 0)


def list_recent(
    session: Session, *, status: str | None = None, device_id: str | None = None, limit: int = 100
) -> list[TripRow]:
    """Trips, most recently changed first (the operator view)."""
    stmt = select(TripRow)
    if status is not None:
        stmt = stmt.where(TripRow.status == status)
    if device_id is not None:
        stmt = stmt.where(TripRow.device_id == device_id)
    stmt = stmt.order_by(TripRow.updated_at.desc(), TripRow.trip_id).limit(limit)
    return list(session.scalars(stmt))
