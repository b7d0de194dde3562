"""The job table, and what is generated from it: the Celery tasks, the beat schedule and the
in-process worker's handlers and periods."""

from __future__ import annotations

import importlib

import pytest
from sqlalchemy.exc import OperationalError

from app.processing import jobs
from app.processing.queue import InProcessWorker
from app.settings import ScheduleSettings, Settings

# The wire names producers send and queued messages carry: never renamed or dropped.
WIRE_NAMES = {
    "roadgrade.process_trip",
    "roadgrade.aggregate_segments",
    "roadgrade.aggregate_dirty",
    "roadgrade.aggregate_chunk",
    "roadgrade.aggregate_dirty_chunk",
    "roadgrade.sweep",
    "roadgrade.finalise_push_sessions",
    "roadgrade.purge_raw_trips",
}


def test_every_wire_name_is_one_entry_with_a_handler_and_policies() -> None:
    table = jobs.job_table()
    assert set(table) == WIRE_NAMES
    for name, job in table.items():
        assert job.name == name and callable(job.handler)
        assert job.retry.on == (OperationalError,)
        assert job.time_limit.hard_s(900) == 900 and job.time_limit.soft_s(900) == 870
    periodic = [job.name for job in jobs.periodic_jobs()]
    # the push finaliser runs before the sweeper when both are due
    assert periodic == [
        "roadgrade.aggregate_dirty",
        "roadgrade.finalise_push_sessions",
        "roadgrade.sweep",
        "roadgrade.purge_raw_trips",
    ]
    with pytest.raises(ValueError, match="not a ScheduleSettings field"):
        jobs.Job("roadgrade.nothing", print, period="nothing_interval_s")
    with pytest.raises(ValueError):
        jobs.TimeLimitPolicy(share=1.5)


def test_celery_tasks_and_beat_schedule_come_from_the_table(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("ROADGRADE_REDIS_URL", "redis://127.0.0.1:1/0")  # never connected
    monkeypatch.setenv("ROADGRADE_TASK_TIME_LIMIT_S", "100")
    monkeypatch.setenv("ROADGRADE_SWEEP_INTERVAL_S", "7")
    celery_app = importlib.import_module("workers.celery_app")
    app = celery_app.create_celery_app(Settings())
    assert app.conf.task_acks_late and app.conf.task_reject_on_worker_lost
    assert app.conf.worker_prefetch_multiplier == 1
    assert app.conf.broker_transport_options["visibility_timeout"] > app.conf.task_time_limit
    beat = app.conf.beat_schedule
    assert set(beat) == {job.name for job in jobs.periodic_jobs()}
    for entry in (beat["roadgrade.sweep"], beat["roadgrade.finalise_push_sessions"]):
        assert entry["schedule"] == 7.0 and entry["options"] == {"expires": 7.0}
    options = celery_app.task_options(jobs.job_table()["roadgrade.process_trip"], Settings().worker)
    assert options["autoretry_for"] == (OperationalError,) and options["max_retries"] == 5
    assert (options["time_limit"], options["soft_time_limit"]) == (100, 90)
    tasks = importlib.import_module("workers.tasks")
    assert set(tasks.TASKS) == WIRE_NAMES
    for name, task in tasks.TASKS.items():
        assert task.name == name and tasks.app.tasks[name].name == name
        assert task.time_limit == 100 and task.autoretry_for == (OperationalError,)


def test_the_in_process_worker_runs_the_table_on_the_schedule() -> None:
    schedule = ScheduleSettings(
        aggregation_interval_s=2, sweep_interval_s=3, retention_interval_s=5
    )
    worker = InProcessWorker(None, schedule, threads=1)  # type: ignore[arg-type]
    assert worker._periods == {
        "roadgrade.aggregate_dirty": 2.0,
        "roadgrade.finalise_push_sessions": 3.0,
        "roadgrade.sweep": 3.0,
        "roadgrade.purge_raw_trips": 5.0,
    }
    with pytest.raises(ValueError, match="unknown task"):
        worker.send("roadgrade.no_such_job")
    worker.send("roadgrade.process_trip", trip_id="t")
    assert worker.pending == 1
