"""Sensor Logger HTTP Push: session parts and their batches, kept as they arrive.

A batch is unique per (device, sessionId, messageId): a retried delivery is a no-op. All the
writes of one device go through `lock_device` first, so the choice of the part a batch joins and
a finaliser's claim of that part never interleave (PostgreSQL: a transaction-level advisory
lock per device; SQLite: the writer's BEGIN IMMEDIATE already serialises every write).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from datetime import datetime

from sqlalchemy import func, select, text, update
from sqlalchemy.orm import Session

from app.store.db import updated_one
from app.store.models import PushMessageRow, PushSessionRow, PushSessionStatus


def lock_device(session: Session, device_id: str) -> None:
    """Serialise this transaction with every other push write of the device."""
    if session.get_bind().dialect.name == "postgresql":
        session.execute(
            text("SELECT pg_advisory_xact_lock(hashtextextended(:key, 0))"),
            {"key": f"roadgrade.push:{device_id}"},
        )


def message_exists(session: Session, device_id: str, session_id: str, message_id: int) -> bool:
    stmt = select(PushMessageRow.id).where(
        PushMessageRow.device_id == device_id,
        PushMessageRow.session_id == session_id,
        PushMessageRow.message_id == message_id,
    )
    return session.scalar(stmt) is not None


def latest_part(session: Session, device_id: str, session_id: str) -> PushSessionRow | None:
    """The session's part with the highest number (the one a new batch may join)."""
    stmt = (
        select(PushSessionRow)
        .where(PushSessionRow.device_id == device_id, PushSessionRow.session_id == session_id)
        .order_by(PushSessionRow.part.desc())
        .limit(1)
    )
    return session.scalars(stmt).one_or_none()


def add_part(
    session: Session,
    *,
    device_id: str,
    session_id: str,
    part: int,
    reported_device_id: str | None,
    now: datetime,
    due_at: datetime,
) -> PushSessionRow:
    row = PushSessionRow(
        device_id=device_id,
        session_id=session_id,
        part=part,
        status=PushSessionStatus.OPEN,
        reported_device_id=reported_device_id,
        n_messages=0,
        n_bytes=0,
        sensors=[],
        notice=None,
        close_reason=None,
        trip_id=None,
        first_seen_at=now,
        last_seen_at=now,
        due_at=due_at,
        closed_at=None,
    )
    session.add(row)
    session.flush()
    return row


def end_other_sessions(
    session: Session, device_id: str, session_id: str, now: datetime, reason: str
) -> int:
    """Make the device's other open parts due now (it started a new recording)."""
    result = session.execute(
        update(PushSessionRow)
        .where(
            PushSessionRow.device_id == device_id,
            PushSessionRow.session_id != session_id,
            PushSessionRow.status == PushSessionStatus.OPEN,
        )
        .values(due_at=now, close_reason=reason)
        .execution_options(synchronize_session=False)
    )
    return int(result.rowcount or 0)  # type: ignore[attr-defined]


def add_message(
    session: Session,
    *,
    device_id: str,
    session_id: str,
    message_id: int,
    part: int,
    body_gzip: bytes,
    body_sha256: str,
    n_bytes: int,
    now: datetime,
) -> None:
    """Insert a batch; a duplicate (device, session, messageId) raises IntegrityError."""
    session.add(
        PushMessageRow(
            device_id=device_id,
            session_id=session_id,
            message_id=message_id,
            part=part,
            body_gzip=body_gzip,
            body_sha256=body_sha256,
            n_bytes=n_bytes,
            received_at=now,
        )
    )
    session.flush()


def due_part_ids(session: Session, now: datetime, limit: int) -> list[int]:
    """Open parts whose time has come, and parts whose finaliser's lease ran out."""
    stmt = (
        select(PushSessionRow.id)
        .where(
            PushSessionRow.status.in_((PushSessionStatus.OPEN, PushSessionStatus.CLOSING)),
            PushSessionRow.due_at <= now,
        )
        .order_by(PushSessionRow.due_at, PushSessionRow.id)
        .limit(limit)
    )
    return list(session.scalars(stmt))


def get_part(session: Session, part_id: int) -> PushSessionRow | None:
    return session.get(PushSessionRow, part_id)


def claim_part(session: Session, part_id: int, now: datetime, lease_until: datetime) -> bool:
    """Take a due part for finalisation (one conditional UPDATE: one finaliser wins)."""
    return updated_one(
        session,
        update(PushSessionRow)
        .where(
            PushSessionRow.id == part_id,
            PushSessionRow.status.in_((PushSessionStatus.OPEN, PushSessionStatus.CLOSING)),
            PushSessionRow.due_at <= now,
        )
        .values(status=PushSessionStatus.CLOSING, due_at=lease_until),
    )


def close_part(
    session: Session, part_id: int, lease_until: datetime, trip_id: str | None, now: datetime
) -> bool:
    """Record the part's trip if this finaliser still holds its lease; frees the batch bodies
    (the trip's raw body holds them now; the rows stay so that late retries stay duplicates)."""
    result = session.execute(
        update(PushSessionRow)
        .where(
            PushSessionRow.id == part_id,
            PushSessionRow.status == PushSessionStatus.CLOSING,
            PushSessionRow.due_at == lease_until,
        )
        .values(status=PushSessionStatus.CLOSED, trip_id=trip_id, closed_at=now)
        .execution_options(synchronize_session=False)
    )
    if result.rowcount != 1:  # type: ignore[attr-defined]
        return False
    row = session.get(PushSessionRow, part_id)
    assert row is not None
    session.execute(
        update(PushMessageRow)
        .where(
            PushMessageRow.device_id == row.device_id,
            PushMessageRow.session_id == row.session_id,
            PushMessageRow.part == row.part,
        )
        .values(body_gzip=None)
        .execution_options(synchronize_session=False)
    )
    return True


def part_bodies(session: Session, part: PushSessionRow) -> Iterator[bytes]:
    """The gzip bodies of a part's batches in messageId order (one row at a time)."""
    stmt = (
        select(PushMessageRow.body_gzip)
        .where(
            PushMessageRow.device_id == part.device_id,
            PushMessageRow.session_id == part.session_id,
            PushMessageRow.part == part.part,
            PushMessageRow.body_gzip.is_not(None),
        )
        .order_by(PushMessageRow.message_id, PushMessageRow.id)
        .execution_options(yield_per=64)
    )
    for body in session.scalars(stmt):
        if body is not None:
            yield body


def list_parts(
    session: Session,
    *,
    device_id: str | None = None,
    statuses: Sequence[str] | None = None,
    limit: int = 100,
) -> list[PushSessionRow]:
    """Most recently active parts first."""
    stmt = select(PushSessionRow)
    if device_id is not None:
        stmt = stmt.where(PushSessionRow.device_id == device_id)
    if statuses:
        stmt = stmt.where(PushSessionRow.status.in_(list(statuses)))
    stmt = stmt.order_by(PushSessionRow.last_seen_at.desc(), PushSessionRow.id.desc())
    return list(session.scalars(stmt.limit(limit)))


def status_counts(session: Session) -> dict[str, int]:
    stmt = select(PushSessionRow.status, func.count()).group_by(PushSessionRow.status)
    counts = {s: 0 for s in (PushSessionStatus.OPEN, PushSessionStatus.CLOSING)}
    counts[PushSessionStatus.CLOSED] = 0
    for status, n in session.execute(stmt):
        counts[str(status)] = int(n)
    return counts
