"""The owner of a stored trip's life: its lease, its attempts and its state transitions.

    new --enqueue_new--> queued --claim--> processing --finish--> processed | rejected
                           ^                   |
                           |                   +--fail--> queued again (attempt counted)
                           |                   |          | rejected (too many)
                           +--requeue_expired--+ (the lease ran out: the worker died)

    any state --reprocess--> queued (attempts reset; a live lease is left to its run)

Only this module moves a trip between states, as pygeoapi's job manager owns the states of its
jobs: the per-trip work (app.processing.trips) loads through `claim`, computes with no
transaction open, and hands what it found to `finish` or, when it raised, to `fail`. A new
trip enters through `enqueue_new` (app.processing.uploads, app.processing.push), the sweeper
requeues through `requeue_expired` (app.processing.sweep), the operator (API and CLI) through
`reprocess`. `enqueue_new` and `requeue_expired` run in their caller's transaction, which
commits (the store never does); the caller sends the messages after that commit.

A trip is claimed with a lease (one conditional UPDATE) so that two workers never process it at
the same time; a worker killed mid-task leaves an expired lease the sweeper requeues. Results
are written only by the lease holder and are idempotent: they are upserted under (trip_id,
ALGORITHM_VERSION), so a redelivered message, a sweeper's requeue or an operator's reprocess
replace the results instead of adding to them.
"""

from __future__ import annotations

import logging
import uuid
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Literal

from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

from app.estimation.products import PassProduct
from app.processing import plausibility
from app.processing.context import ProcessingContext
from app.processing.jobs import PROCESS_TRIP, Sender, send_quietly
from app.store import TripStatus, utcnow
from app.store import fingerprints as store_fingerprints
from app.store import retention as store_retention
from app.store import segments as store_segments
from app.store import trips as store_trips
from app.store.models import TripRow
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


@dataclass(frozen=True)
class Lease:
    """A claimed trip: what the work needs of its row, and the token that proves the claim."""

    trip_id: str
    token: str
    raw_gzip: bytes
    media_type: str
    attempts: int


@dataclass(frozen=True)
class ReplayCheck:
    """A trip's fingerprint, checked against the stored ones before the core; `finish` checks
    the fingerprints stored since `checked_at` again, under the segments' locks."""

    fingerprint: plausibility.TripFingerprint
    segment_ids: frozenset[str]
    checked_at: datetime


@dataclass(frozen=True)
class TripVerdict:
    """What the work found: the result fields to store, the passes, the fingerprint to keep."""

    fields: store_trips.ResultFields
    passes: list[PassProduct] = field(default_factory=list)
    replay: ReplayCheck | None = None

    @classmethod
    def rejected(cls, reason: str | None) -> TripVerdict:
        fields = store_trips.ResultFields(
            status=TripStatus.REJECTED,
            reason=reason,
            source_id="",
            offset_deg=0.0,
            offset_method="none",
            summary={"status": TripStatus.REJECTED, "reason": reason},
        )
        return cls(fields)

    @property
    def processed(self) -> bool:
        return self.fields.status == TripStatus.PROCESSED


@dataclass(frozen=True)
class Reprocessed:
    """What an operator's reprocess did to each trip asked for."""

    queued: list[str]  # queued again, attempts reset
    processing: list[str]  # under a live lease, left to its run (sent all the same)
    missing: list[str]  # no such trip

    @property
    def sent(self) -> list[str]:
        return self.queued + self.processing


def _reject_reason_after(attempts: int) -> str:
    return (
        f"processing failed {attempts} times (an internal error or an interrupted worker); "
        "an operator can reprocess the trip"
    )


class TripManager:
    """Claims, finishes, fails and reprocesses trips in their own short transactions; enqueues
    new trips and requeues expired ones in the caller's (static: no context needed)."""

    def __init__(self, ctx: ProcessingContext) -> None:
        self.ctx = ctx

    @staticmethod
    def enqueue_new(
        session: Session,
        *,
        trip_id: str,
        device_id: str,
        reported_device_id: str,
        vehicle_id: str | None,
        content_type: str,
        raw_gzip: bytes,
        raw_sha256: str,
        raw_size_bytes: int,
        now: datetime,
    ) -> None:
        """(new) -> queued: insert the trip with no attempts, in the caller's transaction (a
        duplicate trip_id raises IntegrityError at the flush). Send PROCESS_TRIP after the
        commit; a lost message is the sweeper's (`requeue_expired`)."""
        store_trips.add(
            session,
            TripRow(
                trip_id=trip_id,
                device_id=device_id,
                reported_device_id=reported_device_id,
                vehicle_id=vehicle_id,
                content_type=content_type,
                raw_gzip=raw_gzip,
                raw_sha256=raw_sha256,
                raw_size_bytes=raw_size_bytes,
                status=TripStatus.QUEUED,
                reason=None,
                summary=None,
                attempts=0,
                created_at=now,
                updated_at=now,
            ),
        )

    @staticmethod
    def requeue_expired(
        session: Session, now: datetime, queued_before: datetime, limit: int
    ) -> list[str]:
        """processing with an expired lease (the worker died) -> queued, and trips queued
        since before `queued_before` (their message was lost) queued afresh, in the caller's
        transaction; the attempt a dead worker used stays counted. Returns the trips to send
        again after the commit (at most `limit`, the longest untouched first)."""
        trip_ids = store_trips.stale_trip_ids(session, now, queued_before, limit)
        store_trips.touch_queued(session, trip_ids, now)
        return trip_ids

    def reprocess(
        self, queue: Sender, trip_ids: Iterable[str] = (), *, all_trips: bool = False
    ) -> Reprocessed:
        """Any state -> queued with the attempts reset (an operator's request, e.g. after an
        algorithm or road network change), committed, then a forced PROCESS_TRIP sent for each
        trip (`all_trips`: every stored trip). A trip under a live lease is left to its run;
        its message is sent too and runs it again if it arrives after that run ended (else it
        finds the lease and does nothing). A trip that does not exist is only reported. A
        message that cannot be sent is logged: the trip stays queued and the sweeper sends it."""
        now = utcnow()
        queued: list[str] = []
        processing: list[str] = []
        missing: list[str] = []
        with self.ctx.db.unit_of_work() as session:
            ids = store_trips.trip_ids(session) if all_trips else list(trip_ids)
            for trip_id in ids:
                if store_trips.requeue(session, trip_id, now, reset_attempts=True):
                    queued.append(trip_id)
                elif store_trips.get(session, trip_id) is None:
                    missing.append(trip_id)
                else:
                    processing.append(trip_id)
        done = Reprocessed(queued, processing, missing)
        for trip_id in done.sent:
            send_quietly(queue, PROCESS_TRIP, trip_id=trip_id, force=True)
        return done

    def claim(self, trip_id: str, *, force: bool = False) -> Lease | TripOutcome:
        """queued -> processing: the lease and the raw body, or why there is nothing to do
        (`force`: again although processed by this algorithm version or given up on)."""
        now = utcnow()
        token = uuid.uuid4().hex
        config = self.ctx.config
        with self.ctx.db.unit_of_work() as session:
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
            if not force and row.attempts >= config.max_attempts:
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
            lease_until = now + timedelta(seconds=config.lease_s)
            if not store_trips.claim(session, trip_id, token, now, lease_until):
                return "leased"
            session.expire_all()
            row = store_trips.get_with_raw(session, trip_id)
            assert row is not None
            return Lease(trip_id, token, row.raw_gzip, row.content_type, row.attempts)

    def check_replay(
        self, lease: Lease, fp: plausibility.TripFingerprint, segment_ids: set[str]
    ) -> tuple[str | None, ReplayCheck]:
        """The replay check before the core: why the trip copies a stored one, or None."""
        checked_at = utcnow()
        with self.ctx.db.unit_of_work(write=False) as session:
            reason = plausibility.replay_reason(
                session, lease.trip_id, fp, segment_ids, self.ctx.config.plausibility
            )
        return reason, ReplayCheck(fp, frozenset(segment_ids), checked_at)

    def fail(self, lease: Lease) -> TripOutcome:
        """processing -> queued (the attempt counts), or rejected after max_attempts. Call it
        from the `except` clause of the work's error (it logs the traceback)."""
        log.exception("processing trip %s failed (attempt %d)", lease.trip_id, lease.attempts)
        give_up = lease.attempts >= self.ctx.config.max_attempts
        with self.ctx.db.unit_of_work() as session:
            store_trips.release(
                session,
                lease.trip_id,
                lease.token,
                utcnow(),
                reject_reason=_reject_reason_after(lease.attempts) if give_up else None,
            )
        return "failed"

    def finish(self, lease: Lease, verdict: TripVerdict) -> TripOutcome:
        """processing -> processed | rejected, with the results, in one transaction; nothing is
        written when the lease was lost (another run took the trip over: its results win)."""
        done = utcnow()
        try:
            with self.ctx.db.unit_of_work() as session:
                verdict = self._recheck_replay(session, lease, verdict)
                owned = store_trips.finish(
                    session,
                    lease.trip_id,
                    lease.token,
                    status=verdict.fields.status,
                    reason=verdict.fields.reason,
                    summary=verdict.fields.summary,
                    algorithm_version=ALGORITHM_VERSION,
                    now=done,
                )
                if not owned:
                    session.rollback()
                    return "superseded"
                changed = store_trips.replace_results(
                    session, lease.trip_id, ALGORITHM_VERSION, verdict.fields, verdict.passes, done
                )
                store_segments.mark_dirty(session, changed)
                if verdict.processed and verdict.replay is not None:
                    fp = verdict.replay.fingerprint
                    store_fingerprints.save_fingerprint(
                        session, lease.trip_id, fp.rate_hz, fp.stored, done
                    )
                else:
                    store_fingerprints.delete_fingerprint(session, lease.trip_id)
        except SQLAlchemyError:
            # Nothing of this transaction was committed (e.g. its connection was killed). Hand
            # the lease back so that the retry (Celery retries database errors) can claim the
            # trip at once rather than after the lease has run out; then let the error through.
            self._release_quietly(lease)
            raise
        log.info("trip %s %s: %d passes", lease.trip_id, verdict.fields.status, len(verdict.passes))
        return "processed" if verdict.processed else "rejected"

    def _recheck_replay(self, session: Session, lease: Lease, verdict: TripVerdict) -> TripVerdict:
        # A copy processed at the same time passed its check before this trip's fingerprint was
        # stored: under the segments' locks, the fingerprints stored since the check (less a
        # lease, for the clocks of other workers and the wait for the locks) are compared too.
        check = verdict.replay
        if check is None or not verdict.processed:
            return verdict
        segment_ids = set(check.segment_ids) | {p.segment_id for p in verdict.passes}
        store_fingerprints.lock_segments(session, sorted(segment_ids))
        reason = plausibility.replay_reason(
            session,
            lease.trip_id,
            check.fingerprint,
            segment_ids,
            self.ctx.config.plausibility,
            stored_since=check.checked_at - timedelta(seconds=self.ctx.config.lease_s),
        )
        return verdict if reason is None else TripVerdict.rejected(reason)

    def _release_quietly(self, lease: Lease) -> None:
        try:
            with self.ctx.db.unit_of_work() as session:
                store_trips.release(
                    session, lease.trip_id, lease.token, utcnow(), reject_reason=None
                )
        except SQLAlchemyError:
            log.warning(
                "could not release the lease of trip %s; it expires on its own", lease.trip_id
            )
