"""Deleting what users and the retention period say must go.

Like every repository module, nothing here commits: the caller's unit of work decides.
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime

from sqlalchemy import delete, select, update
from sqlalchemy.orm import Session

from app.store.models import (
    PassRow,
    TripFingerprintRow,
    TripResultRow,
    TripRow,
    TripStatus,
)

RAW_DELETED_REASON = (
    "the raw trip was deleted after the retention period before it could be processed"
)


# --- a device deleting its own trip --------------------------------------------------------


def delete_trip(session: Session, trip_id: str) -> set[str] | None:
    """Delete a trip with everything derived from it; returns the segments its passes (of any
    algorithm version) touched, to be marked dirty, or None when there is no such trip.

    The children are deleted explicitly rather than left to ON DELETE CASCADE, so that the
    outcome does not depend on SQLite's foreign_keys pragma.
    """
    row = session.get(TripRow, trip_id)
    if row is None:
        return None
    session.expunge(row)
    segments = set(
        session.scalars(select(PassRow.segment_id).where(PassRow.trip_id == trip_id).distinct())
    )
    session.execute(delete(PassRow).where(PassRow.trip_id == trip_id))
    session.execute(delete(TripResultRow).where(TripResultRow.trip_id == trip_id))
    session.execute(delete(TripFingerprintRow).where(TripFingerprintRow.trip_id == trip_id))
    session.execute(delete(TripRow).where(TripRow.trip_id == trip_id))
    return segments


# --- retention of raw bodies ---------------------------------------------------------------


def expired_raw_trip_ids(session: Session, created_before: datetime, limit: int) -> list[str]:
    """Trips uploaded before `created_before` whose raw body is still stored, oldest first."""
    stmt = (
        select(TripRow.trip_id)
        .where(TripRow.raw_deleted_at.is_(None), TripRow.created_at < created_before)
        .order_by(TripRow.created_at)
        .limit(limit)
    )
    return list(session.scalars(stmt))


def clear_raw(session: Session, trip_ids: Sequence[str], version: str, now: datetime) -> int:
    """Empty the raw bodies of `trip_ids` and drop the trip-clock times of their passes.

    Kept: the trip row (owner, status, sha256 of the body, so a re-upload is still recognised),
    its results and its passes (per-segment grade arrays on the segment's own grid, times only
    relative to the pass start), which the aggregation needs. A trip waiting for (re)processing
    cannot be processed any more: see `settle_raw_deleted`. Returns the number of trips cleared.
    """
    ids = list(trip_ids)
    if not ids:
        return 0
    settle_raw_deleted(session, ids, version, now)
    result = session.execute(
        update(TripRow)
        .where(TripRow.trip_id.in_(ids), TripRow.raw_deleted_at.is_(None))
        .values(raw_gzip=b"", raw_deleted_at=now)
        .execution_options(synchronize_session=False)
    )
    session.execute(
        update(PassRow)
        .where(PassRow.trip_id.in_(ids))
        .values(t_start_s=0.0, t_end_s=0.0)
        .execution_options(synchronize_session=False)
    )
    return int(result.rowcount)  # type: ignore[attr-defined]


def settle_raw_deleted(
    session: Session, trip_ids: Sequence[str], version: str, now: datetime
) -> None:
    """Give trips that wait for (re)processing a final status although their raw body is gone:
    the status of their results of `version` if they have some (an operator's reprocess of an
    old trip), else rejected with `RAW_DELETED_REASON`. Any lease is dropped."""
    waiting = list(
        session.scalars(
            select(TripRow.trip_id).where(
                TripRow.trip_id.in_(list(trip_ids)), TripRow.status.not_in(TripStatus.FINAL)
            )
        )
    )
    for trip_id in waiting:
        result = session.get(TripResultRow, (trip_id, version))
        status, reason = (
            (TripStatus.REJECTED, RAW_DELETED_REASON)
            if result is None
            else (result.status, result.reason)
        )
        session.execute(
            update(TripRow)
            .where(TripRow.trip_id == trip_id)
            .values(
                status=status,
                reason=reason,
                lease_token=None,
                lease_until=None,
                processed_at=now,
                updated_at=now,
            )
            .execution_options(synchronize_session=False)
        )
