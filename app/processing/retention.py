"""What the people who drive may ask to be forgotten, and what the service forgets on its own.

- `purge_raw_trips`: the scheduled job (Celery beat or the in-process loop, every
  `retention_interval_s`) that deletes the raw bodies of trips uploaded more than
  `retention_days` ago. The derived passes stay: they are per-segment grade arrays on the
  segment's grid, without positions or clock times (those are cleared too), and the aggregation
  needs them. The consequence: such a trip cannot be reprocessed after an algorithm upgrade.
- `delete_device_trip`: a device deleting one of its trips (`DELETE /v1/trips/{id}`): the trip,
  its raw body, its results, passes and fingerprint are deleted, and the segments it touched are
  marked dirty, so that the next aggregation run recomputes them without it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from datetime import datetime, timedelta

from app.processing.context import ProcessingContext
from app.store import Database, utcnow
from app.store import retention as store_retention
from app.store import segments as store_segments
from app.store.models import TripRow
from app.version import ALGORITHM_VERSION

log = logging.getLogger(__name__)


@dataclass
class RetentionStats:
    trips_cleared: int = 0


def purge_raw_trips(
    ctx: ProcessingContext,
    *,
    retention_days: float | None = None,
    now: datetime | None = None,
    batch: int = 500,
) -> RetentionStats:
    """Delete the raw bodies of the trips uploaded before now - retention_days, in batches of
    one transaction each (a crash in between leaves consistent rows; the next run goes on)."""
    days = ctx.config.retention_days if retention_days is None else retention_days
    now = utcnow() if now is None else now
    before = now - timedelta(days=days)
    stats = RetentionStats()
    while True:
        with ctx.db.unit_of_work() as session:
            ids = store_retention.expired_raw_trip_ids(session, before, batch)
            stats.trips_cleared += store_retention.clear_raw(session, ids, ALGORITHM_VERSION, now)
        if len(ids) < batch:
            break
    if stats.trips_cleared:
        log.info(
            "retention: deleted the raw bodies of %d trips uploaded before %s",
            stats.trips_cleared,
            before.isoformat(),
        )
    return stats


def delete_device_trip(db: Database, device_id: str, trip_id: str) -> bool:
    """Delete `trip_id` if `device_id` uploaded it (False otherwise: the caller answers 404,
    whether the trip is missing or another device's)."""
    with db.unit_of_work() as session:
        # The row lock first: a worker finishing this trip at the same moment then waits, finds
        # the row gone and drops its results ("superseded"), instead of deadlocking with us.
        row = session.get(TripRow, trip_id, with_for_update=True)
        if row is None or row.device_id != device_id:
            return False
        segments = store_retention.delete_trip(session, trip_id) or set()
        store_segments.mark_dirty(session, segments)
    log.info("trip %s deleted by its device; %d segments to re-aggregate", trip_id, len(segments))
    return True
