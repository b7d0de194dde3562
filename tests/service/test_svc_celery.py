"""Real Celery worker processes on the real Redis and PostGIS, fed through the HTTP API.

The SIGKILL-mid-task test (a new worker still processes the trip exactly once, and the
aggregates equal a run without the kill) is in test_svc_faults.py.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import httpx
import pytest

from .conftest import LiveServer, World
from .helpers import CeleryWorker, upload_fleet, wait_for_job, wait_until

pytestmark = [
    pytest.mark.redis,
    pytest.mark.celery,
    pytest.mark.postgis,
    pytest.mark.slow,
    pytest.mark.timeout(400),
]


def trip_status(op: httpx.Client, trip_id: str) -> dict[str, Any]:
    r = op.get(f"/v1/trips/{trip_id}")
    assert r.status_code == 200
    return dict(r.json())


def test_worker_processes_uploads_then_beat_aggregates(
    server_factory: Callable[..., LiveServer],
    start_celery_worker: Callable[..., CeleryWorker],
    pg_clean_url: str,
    redis_clean_url: str,
    small_world: World,
) -> None:
    worker = start_celery_worker(pg_clean_url, redis_clean_url, small_world)
    api = server_factory(pg_clean_url, worker="celery", redis_url=redis_clean_url, min_devices=1)
    _, ids = upload_fleet(api, small_world, n=2)
    with api.operator as op:
        for trip_id in ids:
            wait_until(
                lambda t=trip_id: trip_status(op, t)["status"] == "processed",
                120,
                f"{trip_id} processed",
                worker.log,
            )
        # beat's periodic aggregation of dirty segments publishes them
        stats = wait_until(
            lambda: (
                (s := op.get("/v1/admin/stats").json())["published_segments"] > 0
                and s["dirty_segments"] == 0
                and s["estimates"] == s["published_segments"]
                and s
            ),
            60,
            "periodic aggregation",
            worker.log,
        )
        assert stats["trips"]["processed"] == 2
        # an operator's job through the worker: queued -> running -> succeeded
        job = op.post("/v1/admin/aggregations").json()
        done = wait_for_job(op, job["job_id"], worker.log)
        assert done["status"] == "succeeded" and done["n_done"] == done["n_segments"] > 0
        # nothing changed since the periodic run: no estimate was rewritten
        assert done["n_updated"] == 0
    assert "roadgrade.process_trip" in worker.log()
    # both aggregations were fanned out into chunk tasks that the worker took
    assert "roadgrade.aggregate_dirty_chunk" in worker.log()
    assert "roadgrade.aggregate_chunk" in worker.log()
