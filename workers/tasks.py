"""Celery tasks, one per entry of the job table (app.processing.jobs): thin shells.

Each task is registered under the job's explicit dotted name with its retry and time-limit
policies, takes primitive keyword arguments, and runs the job's handler on this worker process's
context (which opens its own sessions and commits); the handler returns quietly when the row is
gone.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

from celery import Task, signals

# The numeric core (numpy, scipy, the per-trip estimator, CRH) imported here, in the worker's
# main process: prefork pool children start with it loaded (copy-on-write) instead of paying
# 1-2 s of imports in their first task.
from app.aggregation import segment as _crh  # noqa: F401
from app.estimation import filters
from app.estimation import pipeline as _estimator  # noqa: F401
from app.processing.context import ProcessingContext
from app.processing.jobs import Job, job_table
from app.processing.queue import CeleryTaskQueue
from workers.celery_app import app, task_options

log = logging.getLogger(__name__)

# a long-lived process: scipy.signal's import paid once, its compiled recursions per trip
filters.use_compiled_filters()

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


def _register(job: Job) -> Task:
    def run_job(self: Task, **kwargs: Any) -> Any:
        outcome = job.run(context(), CeleryTaskQueue.from_app(app), **kwargs)
        log.info("%s %s: %s", job.name, kwargs, outcome)
        return outcome

    options = task_options(job, app.conf.roadgrade_settings.worker)
    task: Task = app.task(name=job.name, bind=True, **options)(run_job)
    return task


TASKS: dict[str, Task] = {name: _register(job) for name, job in job_table().items()}
