"""The Celery application (production worker and beat): `celery -A workers.celery_app worker`.

This module is an entry point: it builds the settings from the environment (ROADGRADE_*) when
Celery imports it. Reliability settings: a task is acknowledged only after it ran
(`task_acks_late`), requeued when its worker process dies (`task_reject_on_worker_lost`), one
message reserved at a time (`worker_prefetch_multiplier=1`), and the Redis visibility timeout
is longer than the hard time limit, so a running task is never delivered twice for being slow.
"""

from __future__ import annotations

from celery import Celery

from app.processing.names import AGGREGATE_DIRTY, SWEEP
from app.processing.retention import PURGE_RAW_TRIPS
from app.settings import Settings


def create_celery_app(settings: Settings) -> Celery:
    if not settings.redis_url:
        raise RuntimeError(
            "the Celery worker needs ROADGRADE_REDIS_URL (e.g. redis://redis:6379/0)"
        )
    hard = settings.task_time_limit_s
    transport = {"visibility_timeout": settings.resolved_visibility_timeout_s}
    app = Celery(
        "roadgrade",
        broker=settings.redis_url,
        backend=settings.redis_url,
        include=["workers.tasks"],
    )
    app.conf.update(
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_time_limit=hard,
        task_soft_time_limit=max(hard - 30, int(hard * 0.9)),
        broker_transport_options=transport,
        result_backend_transport_options=transport,
        broker_connection_retry_on_startup=True,
        task_serializer="json",
        result_serializer="json",
        accept_content=["json"],
        task_ignore_result=True,
        worker_hijack_root_logger=False,
        worker_send_task_events=False,
        beat_schedule={
            "aggregate-dirty-segments": {
                "task": AGGREGATE_DIRTY,
                "schedule": settings.aggregation_interval_s,
                # A run that could not start before the next one is due is dropped.
                "options": {"expires": settings.aggregation_interval_s},
            },
            "sweep-stale-work": {
                "task": SWEEP,
                "schedule": settings.sweep_interval_s,
                "options": {"expires": settings.sweep_interval_s},
            },
            "purge-expired-raw-trips": {
                "task": PURGE_RAW_TRIPS,
                "schedule": settings.retention_interval_s,
                "options": {"expires": settings.retention_interval_s},
            },
        },
    )
    app.conf.roadgrade_settings = settings
    return app


app = create_celery_app(Settings())
