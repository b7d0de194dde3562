"""Aggregation jobs and their state machine: queued -> running -> succeeded | failed."""

from __future__ import annotations

import hashlib
import uuid
from collections.abc import Sequence
from datetime import datetime

from sqlalchemy import case, func, or_, select, text, update
from sqlalchemy.orm import Session

from app.store.db import updated_one
from app.store.models import AggregationChunkRow, AggregationJobRow, JobStatus

ALL_SEGMENTS_KEY = "all"


def scope_key(segment_ids: Sequence[str] | None) -> str:
    """Identifies the set of segments a job covers (order and duplicates do not matter)."""
    if segment_ids is None:
        return ALL_SEGMENTS_KEY
    digest = hashlib.sha256("\n".join(sorted(set(segment_ids))).encode("utf-8"))
    return digest.hexdigest()


def get(session: Session, job_id: str) -> AggregationJobRow | None:
    return session.get(AggregationJobRow, job_id)


def find_active(session: Session, key: str) -> AggregationJobRow | None:
    stmt = (
        select(AggregationJobRow)
        .where(AggregationJobRow.scope_key == key, AggregationJobRow.status.in_(JobStatus.ACTIVE))
        .order_by(AggregationJobRow.created_at)
        .limit(1)
    )
    return session.scalars(stmt).first()


def create(
    session: Session, segment_ids: Sequence[str] | None, n_segments: int, now: datetime
) -> AggregationJobRow:
    job = AggregationJobRow(
        job_id=uuid.uuid4().hex,
        status=JobStatus.QUEUED,
        scope_key=scope_key(segment_ids),
        segment_ids=None if segment_ids is None else sorted(set(segment_ids)),
        n_segments=n_segments,
        n_done=0,
        n_updated=0,
        error=None,
        lease_until=None,
        created_at=now,
        updated_at=now,
    )
    session.add(job)
    session.flush()
    return job


def start(session: Session, job_id: str, now: datetime, lease_until: datetime) -> bool:
    """queued (or running with an expired lease) -> running; False if someone else runs it."""
    return updated_one(
        session,
        update(AggregationJobRow)
        .where(
            AggregationJobRow.job_id == job_id,
            or_(
                AggregationJobRow.status == JobStatus.QUEUED,
                (AggregationJobRow.status == JobStatus.RUNNING)
                & (AggregationJobRow.lease_until < now),
            ),
        )
        .values(status=JobStatus.RUNNING, started_at=now, updated_at=now, lease_until=lease_until),
    )


def progress(
    session: Session,
    job_id: str,
    n_done: int,
    n_updated: int,
    now: datetime,
    lease_until: datetime,
) -> None:
    session.execute(
        update(AggregationJobRow)
        .where(AggregationJobRow.job_id == job_id)
        .values(n_done=n_done, n_updated=n_updated, updated_at=now, lease_until=lease_until)
        .execution_options(synchronize_session=False)
    )


def finish(
    session: Session, job_id: str, status: str, now: datetime, error: str | None = None
) -> None:
    session.execute(
        update(AggregationJobRow)
        .where(AggregationJobRow.job_id == job_id)
        .values(status=status, finished_at=now, updated_at=now, error=error, lease_until=None)
        .execution_options(synchronize_session=False)
    )


def stale_job_ids(session: Session, now: datetime, queued_before: datetime) -> list[str]:
    stmt = select(AggregationJobRow.job_id).where(
        or_(
            (AggregationJobRow.status == JobStatus.QUEUED)
            & (AggregationJobRow.updated_at < queued_before),
            (AggregationJobRow.status == JobStatus.RUNNING) & (AggregationJobRow.lease_until < now),
        )
    )
    return list(session.scalars(stmt))


def touch(session: Session, job_ids: Sequence[str], now: datetime) -> None:
    if not job_ids:
        return
    session.execute(
        update(AggregationJobRow)
        .where(AggregationJobRow.job_id.in_(list(job_ids)))
        .values(updated_at=now)
        .execution_options(synchronize_session=False)
    )


def lock_scope(session: Session, key: str) -> None:
    """Serialise job creation for one scope until the transaction ends (PostgreSQL); on SQLite
    the write session's BEGIN IMMEDIATE already does."""
    if session.get_bind().dialect.name == "postgresql":
        session.execute(
            text("SELECT pg_advisory_xact_lock(hashtextextended(:key, 0))"),
            {"key": f"roadgrade.jobscope:{key}"},
        )


def list_recent(
    session: Session, *, status: str | None = None, limit: int = 50
) -> list[AggregationJobRow]:
    """Aggregation jobs, newest first."""
    stmt = select(AggregationJobRow)
    if status is not None:
        stmt = stmt.where(AggregationJobRow.status == status)
    stmt = stmt.order_by(AggregationJobRow.created_at.desc(), AggregationJobRow.job_id)
    return list(session.scalars(stmt.limit(limit)))


# --- a job's chunks --------------------------------------------------------------------------


def add_chunks(
    session: Session, job_id: str, chunks: Sequence[Sequence[str]], now: datetime
) -> None:
    """Split the job: chunk i aggregates `chunks[i]`."""
    for index, segment_ids in enumerate(chunks):
        session.add(
            AggregationChunkRow(
                job_id=job_id,
                chunk_index=index,
                segment_ids=list(segment_ids),
                status=JobStatus.QUEUED,
                n_done=0,
                n_updated=0,
                updated_at=now,
            )
        )
    session.flush()


def has_chunks(session: Session, job_id: str) -> bool:
    stmt = select(AggregationChunkRow.chunk_index).where(AggregationChunkRow.job_id == job_id)
    return session.scalars(stmt.limit(1)).first() is not None


def open_chunks(session: Session, job_id: str) -> list[int]:
    """The indices of the job's chunks not done yet."""
    stmt = (
        select(AggregationChunkRow.chunk_index)
        .where(AggregationChunkRow.job_id == job_id, AggregationChunkRow.status == JobStatus.QUEUED)
        .order_by(AggregationChunkRow.chunk_index)
    )
    return list(session.scalars(stmt))


def chunk_segments(session: Session, job_id: str, chunk_index: int) -> list[str] | None:
    """The segments of a chunk not done yet; None when it is done or gone."""
    stmt = select(AggregationChunkRow.segment_ids).where(
        AggregationChunkRow.job_id == job_id,
        AggregationChunkRow.chunk_index == chunk_index,
        AggregationChunkRow.status == JobStatus.QUEUED,
    )
    ids = session.scalars(stmt).first()
    return None if ids is None else list(ids)


def finish_chunk(
    session: Session, job_id: str, chunk_index: int, n_done: int, n_updated: int, now: datetime
) -> bool:
    """Record a chunk's counts once (a chunk run twice counts once); False if it was done."""
    return updated_one(
        session,
        update(AggregationChunkRow)
        .where(
            AggregationChunkRow.job_id == job_id,
            AggregationChunkRow.chunk_index == chunk_index,
            AggregationChunkRow.status == JobStatus.QUEUED,
        )
        .values(status=JobStatus.SUCCEEDED, n_done=n_done, n_updated=n_updated, updated_at=now),
    )


def chunk_totals(session: Session, job_id: str) -> tuple[int, int, int]:
    """(chunks not done, segments done, estimates updated) of the job's chunks."""
    still_open = func.coalesce(
        func.sum(case((AggregationChunkRow.status == JobStatus.QUEUED, 1), else_=0)), 0
    )
    stmt = select(
        still_open,
        func.coalesce(func.sum(AggregationChunkRow.n_done), 0),
        func.coalesce(func.sum(AggregationChunkRow.n_updated), 0),
    ).where(AggregationChunkRow.job_id == job_id)
    n_open, n_done, n_updated = session.execute(stmt).one()
    return int(n_open), int(n_done), int(n_updated)
