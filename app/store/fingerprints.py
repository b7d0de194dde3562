"""Replay fingerprints of processed trips, and the locks that make the replay check race-free.

A fingerprint holds no position and no clock (app.estimation.plausibility), so it is kept after
the retention period: it recognises replays of old trips. Like every repository module, nothing
here commits: the caller's unit of work decides.
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime

from sqlalchemy import delete, select, text
from sqlalchemy.orm import Session

from app.store.models import PassRow, TripFingerprintRow


def lock_segments(session: Session, segment_ids: Sequence[str]) -> None:
    """Serialise the replay check of trips that share a segment, until the transaction ends.

    Two copies of one recording cover the same segments, so taking these locks (in sorted
    order: no deadlock) before reading the candidates and writing the new fingerprint means that
    of two copies finishing at once one always sees the other. PostgreSQL only; SQLite's single
    writer already serialises the finishing transactions.
    """
    if session.get_bind().dialect.name != "postgresql":
        return
    for segment_id in sorted(set(segment_ids)):
        session.execute(
            text("SELECT pg_advisory_xact_lock(hashtextextended(:key, 0))"),
            {"key": f"roadgrade.fingerprint:{segment_id}"},
        )


def candidate_fingerprints(
    session: Session,
    segment_ids: Sequence[str],
    exclude_trip_id: str,
    limit: int,
    *,
    stored_since: datetime | None = None,
) -> list[tuple[str, float, bytes]]:
    """(trip_id, rate_hz, fingerprint) of the most recent other trips with a pass (of any
    algorithm version) on any of `segment_ids`: a replay drives where its original did.
    `stored_since` keeps only the fingerprints stored from then on."""
    ids = sorted(set(segment_ids))
    if not ids:
        return []
    trips_on_segments = (
        select(PassRow.trip_id)
        .where(PassRow.segment_id.in_(ids), PassRow.trip_id != exclude_trip_id)
        .distinct()
    )
    stmt = select(
        TripFingerprintRow.trip_id, TripFingerprintRow.rate_hz, TripFingerprintRow.fingerprint
    ).where(TripFingerprintRow.trip_id.in_(trips_on_segments))
    if stored_since is not None:
        stmt = stmt.where(TripFingerprintRow.created_at >= stored_since)
    stmt = stmt.order_by(TripFingerprintRow.created_at.desc()).limit(limit)
    return [(str(t), float(r), bytes(f)) for t, r, f in session.execute(stmt)]


def save_fingerprint(
    session: Session, trip_id: str, rate_hz: float, fingerprint: bytes, now: datetime
) -> None:
    row = session.get(TripFingerprintRow, trip_id)
    if row is None:
        row = TripFingerprintRow(trip_id=trip_id)
        session.add(row)
    row.rate_hz = float(rate_hz)
    row.fingerprint = fingerprint
    row.created_at = now
    session.flush()


def delete_fingerprint(session: Session, trip_id: str) -> None:
    session.execute(delete(TripFingerprintRow).where(TripFingerprintRow.trip_id == trip_id))
