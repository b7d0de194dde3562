"""Per-trip orchestration: claim the trip, run the core's per-trip stage, store the results.

Idempotent: results are upserted under (trip_id, ALGORITHM_VERSION), so a redelivered message,
a sweeper's requeue or an operator's reprocess replace the results instead of adding to them.
A trip is claimed with a lease (one conditional UPDATE) so that two workers never process it at
the same time; a worker killed mid-task leaves an expired lease the sweeper requeues.
"""

from __future__ import annotations

import logging
import uuid
from datetime import timedelta
from typing import Literal

from sqlalchemy.exc import SQLAlchemyError

from app.processing import plausibility
from app.processing.context import ProcessingContext
from app.processing.decode import (
    MalformedBodyError,
    UnsupportedBodyError,
    decode_trip,
    gunzip_capped,
)
from app.store import TripStatus, utcnow
from app.store import retention as store_retention
from app.store import segments as store_segments
from app.store import trips as store_trips
from app.trips import TripError
from app.version import ALGORITHM_VERSION

log = logging.getLogger(__name__)

TripOutcome = Literal[
    "processed",
    "rejected",
    "missing",
    "already_done",
    "leased",
    "superseded",
    "failed",
    "gave_up",
    "raw_deleted",
]


def _reject_reason_after(attempts: int) -> str:
    return (
        f"processing failed {attempts} times (an internal error or an interrupted worker); "
        "an operator can reprocess the trip"
    )


def _rejected_fields(reason: str | None) -> store_trips.ResultFields:
    return store_trips.ResultFields(
        status=TripStatus.REJECTED,
        reason=reason,
        source_id="",
        offset_deg=0.0,
        offset_method="none",
        summary={"status": TripStatus.REJECTED, "reason": reason},
    )


def _release_quietly(ctx: ProcessingContext, trip_id: str, token: str) -> None:
    try:
        with ctx.db.unit_of_work() as session:
            store_trips.release(session, trip_id, token, utcnow(), reject_reason=None)
    except SQLAlchemyError:
        log.warning("could not release the lease of trip %s; it expires on its own", trip_id)


def process_trip(ctx: ProcessingContext, trip_id: str, *, force: bool = False) -> TripOutcome:
    """Process one stored trip. Returns what happened; never raises for bad trip data."""
    from app.estimation.pipeline import estimate_trip

    now = utcnow()
    token = uuid.uuid4().hex
    with ctx.db.unit_of_work() as session:
        row = store_trips.get(session, trip_id)
        if row is None:
            return "missing"
        if row.raw_deleted_at is not None:
            # past the retention period there is nothing left to process: keep the results
            store_retention.settle_raw_deleted(session, [trip_id], ALGORITHM_VERSION, now)
            return "raw_deleted"
        if (
            not force
            and row.status in TripStatus.FINAL
            and row.algorithm_version == ALGORITHM_VERSION
        ):
            return "already_done"
        if not force and row.attempts >= ctx.config.max_attempts:
            # Claim just to be allowed to write the rejection.
            if store_trips.claim(session, trip_id, token, now, now):
                store_trips.release(
                    session,
                    trip_id,
                    token,
                    now,
                    reject_reason=_reject_reason_after(row.attempts),
                )
            return "gave_up"
        lease_until = now + timedelta(seconds=ctx.config.lease_s)
        if not store_trips.claim(session, trip_id, token, now, lease_until):
            return "leased"
        session.expire_all()
        row = store_trips.get_with_raw(session, trip_id)
        assert row is not None
        raw_gzip, media_type, attempts = row.raw_gzip, row.content_type, row.attempts

    # The core runs outside any transaction: no lock is held while it computes.
    try:
        reason: str | None = None
        try:
            body = gunzip_capped(raw_gzip, ctx.config.trip_limits.max_decompressed_bytes)
            trip = decode_trip(body, media_type, ctx.config.trip_limits)
        except TripError as exc:
            trip, reason = None, f"{exc.field}: {exc.message}"
        except (MalformedBodyError, UnsupportedBodyError) as exc:
            trip, reason = None, str(exc)
        result = None
        fp = None
        if trip is not None:
            reason = plausibility.implausible_reason(trip, ctx.config.plausibility)
        if trip is not None and reason is None:
            fp = plausibility.fingerprint_trip(trip, ctx.config.plausibility)
            result = estimate_trip(trip, ctx.network(), ctx.dem(), ctx.params)
    except Exception:
        log.exception("processing trip %s failed (attempt %d)", trip_id, attempts)
        with ctx.db.unit_of_work() as session:
            give_up = attempts >= ctx.config.max_attempts
            store_trips.release(
                session,
                trip_id,
                token,
                utcnow(),
                reject_reason=_reject_reason_after(attempts) if give_up else None,
            )
        return "failed"

    done = utcnow()
    if result is None:
        fields = _rejected_fields(reason)
        passes = []
    else:
        summary = result.summary()
        fields = store_trips.ResultFields(
            status=result.status,
            reason=result.reason,
            source_id=result.source_id,
            offset_deg=float(result.offset_deg),
            offset_method=result.offset_method,
            summary=summary,
        )
        passes = list(result.passes) if result.status == TripStatus.PROCESSED else []
    try:
        with ctx.db.unit_of_work() as session:
            if fp is not None and fields.status == TripStatus.PROCESSED:
                replay = plausibility.replay_reason(
                    session, trip_id, fp, {p.segment_id for p in passes}, ctx.config.plausibility
                )
                if replay is not None:
                    fields, passes = _rejected_fields(replay), []
            owned = store_trips.finish(
                session,
                trip_id,
                token,
                status=fields.status,
                reason=fields.reason,
                summary=fields.summary,
                algorithm_version=ALGORITHM_VERSION,
                now=done,
            )
            if not owned:
                # Our lease expired and another run took the trip over: its results win.
                session.rollback()
                return "superseded"
            changed = store_trips.replace_results(
                session, trip_id, ALGORITHM_VERSION, fields, passes, done
            )
            store_segments.mark_dirty(session, changed)
            if fp is not None and fields.status == TripStatus.PROCESSED:
                store_retention.save_fingerprint(session, trip_id, fp.rate_hz, fp.stored, done)
            else:
                store_retention.delete_fingerprint(session, trip_id)
    except SQLAlchemyError:
        # Nothing of this transaction was committed (e.g. its connection was killed). Hand the
        # lease back so that the retry (Celery retries database errors) can claim the trip at
        # once rather than after the lease has run out; then let the error reach the caller.
        _release_quietly(ctx, trip_id, token)
        raise
    log.info("trip %s %s: %d passes", trip_id, fields.status, len(passes))
    return "processed" if fields.status == TripStatus.PROCESSED else "rejected"
