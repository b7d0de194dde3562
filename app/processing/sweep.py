"""The sweeper: requeue work that a lost message or a killed worker left behind.

Trips queued for longer than `sweep_age_s` (their message was lost, e.g. the broker restarted
or the API could not publish) and trips whose processing lease expired (the worker died) are
sent again; processing is idempotent, so a duplicate message costs one no-op. Aggregation jobs
are treated the same way.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from datetime import timedelta

from app.processing.context import ProcessingContext
from app.processing.jobs import AGGREGATE_SEGMENTS, PROCESS_TRIP, Sender
from app.processing.trip_manager import TripManager
from app.store import jobs as store_jobs
from app.store import utcnow

log = logging.getLogger(__name__)


@dataclass
class SweepStats:
    trips_requeued: int = 0
    jobs_requeued: int = 0


def sweep(
    ctx: ProcessingContext,
    queue: Sender,
    *,
    queued_age_s: float | None = None,
    limit: int = 1000,
) -> SweepStats:
    now = utcnow()
    age = ctx.config.sweep_age_s if queued_age_s is None else queued_age_s
    queued_before = now - timedelta(seconds=age)
    with ctx.db.unit_of_work() as session:
        trip_ids = TripManager.requeue_expired(session, now, queued_before, limit)
        job_ids = store_jobs.stale_job_ids(session, now, queued_before)
        store_jobs.touch(session, job_ids, now)
    # Enqueue only after the commit that made the rows queued again.
    for trip_id in trip_ids:
        queue.send(PROCESS_TRIP, trip_id=trip_id)
    for job_id in job_ids:
        queue.send(AGGREGATE_SEGMENTS, job_id=job_id)
    if trip_ids or job_ids:
        log.warning(
            "sweeper requeued %d trips and %d aggregation jobs", len(trip_ids), len(job_ids)
        )
    return SweepStats(len(trip_ids), len(job_ids))
