"""Celery tasks: thin shells over app.processing, with explicit dotted names.

Each task takes primitive ids, runs the same orchestration as the in-process worker (which opens
its own sessions and commits), and returns quietly when the row is gone. Only transient database
errors are retried.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

from celery import Task, signals
from sqlalchemy.exc import OperationalError

from app.processing import aggregation, push, retention, sweep, trips
from app.processing.context import ProcessingContext
from app.processing.names import AGGREGATE_DIRTY, AGGREGATE_SEGMENTS, PROCESS_TRIP, SWEEP
from app.processing.queue import CeleryTaskQueue
from app.processing.retention import PURGE_RAW_TRIPS
from workers.celery_app import app

log = logging.getLogger(__name__)

_ctx: ProcessingContext | None = None
_ctx_lock = threading.Lock()


def context() -> ProcessingContext:
    """This worker process's context (engine, caches), created on first use after the fork."""
    global _ctx
    if _ctx is None:
        with _ctx_lock:
            if _ctx is None:
                _ctx = ProcessingContext.from_settings(app.conf.roadgrade_settings)
    return _ctx


@signals.worker_process_init.connect
def _reset_after_fork(**_: Any) -> None:
    # A pool child must not reuse the parent's connections.
    global _ctx
    _ctx = None


_TRANSIENT = (OperationalError,)
_RETRY = {
    "autoretry_for": _TRANSIENT,
    "retry_backoff": True,
    "retry_backoff_max": 60,
    "max_retries": 5,
}


@app.task(name=PROCESS_TRIP, bind=True, **_RETRY)
def process_trip(self: Task, trip_id: str, force: bool = False) -> str:
    outcome = trips.process_trip(context(), trip_id, force=force)
    log.info("process_trip %s: %s", trip_id, outcome)
    return outcome


@app.task(name=AGGREGATE_SEGMENTS, bind=True, **_RETRY)
def aggregate_segments(self: Task, job_id: str) -> str:
    outcome = aggregation.run_job(context(), job_id)
    log.info("aggregate_segments %s: %s", job_id, outcome)
    return outcome


@app.task(name=AGGREGATE_DIRTY, bind=True, **_RETRY)
def aggregate_dirty(self: Task) -> dict[str, int]:
    return aggregation.aggregate_dirty(context()).__dict__


@app.task(name=SWEEP, bind=True, **_RETRY)
def sweep_stale(self: Task) -> dict[str, int]:
    return sweep.sweep(context(), CeleryTaskQueue.from_app(app)).__dict__


@app.task(name=push.FINALISE_PUSH_SESSIONS, bind=True, **_RETRY)
def finalise_push_sessions(self: Task) -> dict[str, int]:
    stats = push.finalise_push_sessions(context(), CeleryTaskQueue.from_app(app))
    return stats.__dict__


# Beat runs the push finaliser next to the sweeper (beat imports this module with the app's
# `include`, before it reads the schedule).
app.conf.beat_schedule.setdefault(
    "finalise-push-sessions",
    {
        "task": push.FINALISE_PUSH_SESSIONS,
        "schedule": app.conf.roadgrade_settings.sweep_interval_s,
        "options": {"expires": app.conf.roadgrade_settings.sweep_interval_s},
    },
)


@app.task(name=PURGE_RAW_TRIPS, bind=True, **_RETRY)
def purge_raw_trips(self: Task) -> dict[str, int]:
    return retention.purge_raw_trips(context()).__dict__


__all__ = [
    "aggregate_dirty",
    "aggregate_segments",
    "finalise_push_sessions",
    "process_trip",
    "purge_raw_trips",
    "sweep_stale",
]
