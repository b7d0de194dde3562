"""The Celery application (production worker and beat): `celery -A workers.celery_app worker`.

This module is an entry point: it builds the settings from the environment (ROADGRADE_*) when
Celery imports it. The tasks (workers.tasks) and the beat schedule are generated from the job
table (app.processing.jobs). Reliability settings: a task is acknowledged only after it ran
(`task_acks_late`), requeued when its worker process dies (`task_reject_on_worker_lost`), one
message reserved at a time (`worker_prefetch_multiplier=1`), and the Redis visibility timeout
is longer than the hard time limit, so a running task is never delivered twice for being slow;
a periodic run that could not start before the next one is due expires.
"""

from __future__ import annotations

from typing import Any

from celery import Celery

from app.processing.jobs import WHOLE_TASK_TIME_LIMIT, Job, periodic_jobs
from app.settings import ScheduleSettings, Settings, WorkerSettings


def task_options(job: Job, worker: WorkerSettings) -> dict[str, Any]:
    """The Celery options of a job's task: its retry and time-limit policies."""
    limit_s = worker.task_time_limit_s
    return {
        "autoretry_for": job.retry.on,
        "retry_backoff": True,
        "retry_backoff_max": job.retry.backoff_max_s,
        "max_retries": job.retry.max_retries,
        "time_limit": job.time_limit.hard_s(limit_s),
        "soft_time_limit": job.time_limit.soft_s(limit_s),
    }


def beat_schedule(schedule: ScheduleSettings) -> dict[str, dict[str, Any]]:
    """One beat entry per periodic job, named after its task; a run expires after a period."""
    entries = {}
    for job in periodic_jobs():
        period_s = job.period_s(schedule)
        entries[job.name] = {
            "task": job.name,
            "schedule": period_s,
            "options": {"expires": period_s},
        }
    return entries


def create_celery_app(settings: Settings) -> Celery:
    worker = settings.worker
    if not worker.redis_url:
        raise RuntimeError(
            "the Celery worker needs ROADGRADE_REDIS_URL (e.g. redis://redis:6379/0)"
        )
    transport = {"visibility_timeout": worker.resolved_visibility_timeout_s}
    app = Celery(
        "roadgrade",
        broker=worker.redis_url,
        backend=worker.redis_url,
        include=["workers.tasks"],
    )
    app.conf.update(
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_time_limit=WHOLE_TASK_TIME_LIMIT.hard_s(worker.task_time_limit_s),
        task_soft_time_limit=WHOLE_TASK_TIME_LIMIT.soft_s(worker.task_time_limit_s),
        broker_transport_options=transport,
        result_backend_transport_options=transport,
        broker_connection_retry_on_startup=True,
        task_serializer="json",
        result_serializer="json",
        accept_content=["json"],
        task_ignore_result=True,
        worker_hijack_root_logger=False,
        worker_send_task_events=False,
        beat_schedule=beat_schedule(settings.schedule),
    )
    app.conf.roadgrade_settings = settings
    return app


app = create_celery_app(Settings())
