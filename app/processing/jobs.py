"""The job table: every background job of the service, declared once.

An entry says what a job is called on the wire, which processing function handles it, whether it
also runs periodically (and which setting of `ScheduleSettings` is its period), which errors are
worth a retry and how long one run may take. From this table `workers/` generates the Celery
tasks and the beat schedule, and `InProcessWorker` (the embedded default) its handlers and its
periodic loop: a new job is one entry here.

The wire name is what producers send and what messages already queued in Redis carry: a name is
never changed or dropped. Handlers are functions of app.processing that take the
`ProcessingContext` and primitive keyword arguments (ids, flags), load what they need and return
quietly when a row is gone (idempotent); a handler that finds more work to do (the sweeper, the
push finaliser) is also handed the queue to send it to (``enqueues=True``).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from sqlalchemy.exc import OperationalError

from app.settings import ScheduleSettings

if TYPE_CHECKING:
    from app.processing.context import ProcessingContext

PROCESS_TRIP = "roadgrade.process_trip"
AGGREGATE_SEGMENTS = "roadgrade.aggregate_segments"
AGGREGATE_DIRTY = "roadgrade.aggregate_dirty"
AGGREGATE_CHUNK = "roadgrade.aggregate_chunk"
AGGREGATE_DIRTY_CHUNK = "roadgrade.aggregate_dirty_chunk"
SWEEP = "roadgrade.sweep"
FINALISE_PUSH_SESSIONS = "roadgrade.finalise_push_sessions"
PURGE_RAW_TRIPS = "roadgrade.purge_raw_trips"

log = logging.getLogger(__name__)


class Sender(Protocol):
    """Where jobs are sent by name (a `TaskQueue`: Celery, the in-process worker)."""

    def send(self, name: str, **kwargs: Any) -> None: ...


def send_quietly(queue: Sender, name: str, **kwargs: Any) -> None:
    """Send after the commit that made the row visible; if the broker is down the row stays
    queued and the sweeper sends it later, so the caller need not fail."""
    try:
        queue.send(name, **kwargs)
    except Exception:
        log.exception("could not enqueue %s %s; the sweeper will requeue it", name, kwargs)


@dataclass(frozen=True)
class RetryPolicy:
    """Errors a run is tried again for (by Celery, with exponential backoff up to
    `backoff_max_s`); anything else would fail the same way again."""

    on: tuple[type[BaseException], ...]
    max_retries: int = 5
    backoff_max_s: int = 60


# A lost connection, a killed backend, a deadlock victim: the unit of work was rolled back whole
# and the same run can succeed a moment later.
TRANSIENT_DATABASE_ERRORS = RetryPolicy(on=(OperationalError,))


@dataclass(frozen=True)
class TimeLimitPolicy:
    """A run's hard and soft time limits as a share of ROADGRADE_TASK_TIME_LIMIT_S.

    Never more than the whole: the Redis visibility timeout and the processing leases are sized
    on the configured limit, so a longer run would be delivered twice. The soft limit (an
    exception in the run, which then hands its lease back) comes 30 s, or a tenth, earlier.
    """

    share: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 < self.share <= 1.0:
            raise ValueError(f"a time limit share must be in (0, 1], not {self.share}")

    def hard_s(self, task_time_limit_s: int) -> int:
        return max(1, int(task_time_limit_s * self.share))

    def soft_s(self, task_time_limit_s: int) -> int:
        hard = self.hard_s(task_time_limit_s)
        return max(hard - 30, int(hard * 0.9))


WHOLE_TASK_TIME_LIMIT = TimeLimitPolicy()


@dataclass(frozen=True)
class Job:
    """One entry of the job table.

    Attributes
    ----------
    name : the wire name (Celery task name), ``roadgrade.<verb>``.
    handler : ``handler(ctx, **kwargs)``, or ``handler(ctx, queue, **kwargs)`` with `enqueues`.
    period : the field of `ScheduleSettings` holding the period in seconds of a job that also
        runs on its own (beat, the in-process loop); None: only when sent.
    enqueues : the handler sends follow-up jobs and takes the queue to send them to.
    retry, time_limit : policies of a run.
    """

    name: str
    handler: Callable[..., object]
    period: str | None = None
    enqueues: bool = False
    retry: RetryPolicy = TRANSIENT_DATABASE_ERRORS
    time_limit: TimeLimitPolicy = WHOLE_TASK_TIME_LIMIT

    def __post_init__(self) -> None:
        if self.period is not None and self.period not in ScheduleSettings.model_fields:
            raise ValueError(f"job {self.name}: {self.period!r} is not a ScheduleSettings field")

    def period_s(self, schedule: ScheduleSettings) -> float | None:
        return None if self.period is None else float(getattr(schedule, self.period))

    def run(self, ctx: ProcessingContext, queue: Sender, **kwargs: Any) -> Any:
        """Run the handler; returns its outcome as JSON-able values (a result message)."""
        args = (ctx, queue) if self.enqueues else (ctx,)
        result = self.handler(*args, **kwargs)
        if dataclasses.is_dataclass(result) and not isinstance(result, type):
            return dataclasses.asdict(result)
        return result


@functools.cache
def job_table() -> dict[str, Job]:
    """Every job by wire name, in the order periodic jobs due at the same moment run in."""
    # The handlers' modules send jobs by the names above, so they are imported here, once.
    from app.processing import aggregation, push, retention, sweep, trips

    jobs = (
        Job(PROCESS_TRIP, trips.process_stored_trip),
        # an aggregation is fanned out: its chunks are tasks of their own, run in parallel
        Job(AGGREGATE_SEGMENTS, aggregation.fan_out_job, enqueues=True),
        Job(AGGREGATE_CHUNK, aggregation.run_chunk),
        Job(
            AGGREGATE_DIRTY,
            aggregation.fan_out_dirty,
            period="aggregation_interval_s",
            enqueues=True,
        ),
        Job(AGGREGATE_DIRTY_CHUNK, aggregation.aggregate_listed),
        # before the sweeper: the trips of the sessions it closes are enqueued at once
        Job(
            FINALISE_PUSH_SESSIONS,
            push.finalise_push_sessions,
            period="sweep_interval_s",
            enqueues=True,
        ),
        Job(SWEEP, sweep.sweep, period="sweep_interval_s", enqueues=True),
        Job(PURGE_RAW_TRIPS, retention.purge_raw_trips, period="retention_interval_s"),
    )
    return {job.name: job for job in jobs}


def periodic_jobs() -> list[Job]:
    return [job for job in job_table().values() if job.period is not None]
