"""Aggregation jobs fanned out in chunks: the same result however they are split and in
whatever order, or however many threads, the chunks run; a chunk run twice counts once."""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any

import pytest
import sqlalchemy as sa

from app.processing import aggregation
from app.processing.context import ProcessingContext
from app.processing.jobs import AGGREGATE_CHUNK, AGGREGATE_DIRTY_CHUNK
from app.processing.queue import InProcessWorker
from app.processing.trips import process_stored_trip
from app.settings import Settings
from app.store import Database
from app.store import segments as store_segments
from app.store.models import SegmentEstimateRow

from .conftest import World
from .helpers import load_world, sql


class Recorder:
    """A queue that keeps what is sent to it."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, dict[str, Any]]] = []

    def send(self, name: str, **kwargs: Any) -> None:
        self.sent.append((name, kwargs))


@pytest.fixture
def processed(sqlite_url: str, small_world: World) -> ProcessingContext:
    """The small world's trips processed (passes stored), nothing aggregated yet."""
    settings = Settings.build(
        database_url=sqlite_url, dem=small_world.dem_path, min_devices=1, worker="none"
    )
    ctx = ProcessingContext.from_settings(settings, Database(sqlite_url))
    for trip_id in load_world(ctx.db, small_world):
        assert process_stored_trip(ctx, trip_id) == "processed"
    return ctx


def stored_estimates(ctx: ProcessingContext) -> dict[str, tuple[Any, ...]]:
    """Every estimate's content (all but its time stamp), to compare runs exactly."""
    cols = [c for c in SegmentEstimateRow.__table__.c if c.name != "updated_at"]
    with ctx.db.unit_of_work(write=False) as s:
        return {row[0]: tuple(row) for row in s.execute(sa.select(*cols))}


def forget_estimates(ctx: ProcessingContext) -> None:
    with ctx.db.unit_of_work() as s:
        s.execute(sa.delete(SegmentEstimateRow))


def with_chunks(ctx: ProcessingContext, size: int) -> ProcessingContext:
    """The same database and parameters, `size` segments per chunk."""
    return ProcessingContext(ctx.db, dataclasses.replace(ctx.config, chunk_segments=size))


def new_job(ctx: ProcessingContext) -> str:
    return aggregation.request_job(ctx.db, Recorder(), None).job_id


def job_row(url: str, job_id: str) -> tuple[Any, ...]:
    rows = sql(
        url,
        "SELECT status, n_segments, n_done, n_updated FROM aggregation_jobs WHERE job_id = :j",
        j=job_id,
    )
    return tuple(rows[0])


def n_chunks(url: str, job_id: str) -> int:
    return int(
        sql(url, "SELECT count(*) FROM aggregation_chunks WHERE job_id = :j", j=job_id)[0][0]
    )


def test_a_job_gives_the_same_result_however_it_is_split(
    processed: ProcessingContext, sqlite_url: str
) -> None:
    ctx = processed
    with ctx.db.unit_of_work(write=False) as s:
        n_segments = store_segments.count(s)
    results = []
    for size in (1, 3, n_segments):
        forget_estimates(ctx)
        job_id = new_job(ctx)
        assert aggregation.run_job(ctx, job_id, chunk_segments=size) == "succeeded"
        assert n_chunks(sqlite_url, job_id) == math.ceil(n_segments / size)
        results.append((job_row(sqlite_url, job_id), stored_estimates(ctx)))
    (job, estimates), *others = results
    assert job == ("succeeded", n_segments, n_segments, len(estimates)) and estimates
    for other in others:
        assert other == (job, estimates)


def test_chunks_in_any_order_and_twice_count_once(
    processed: ProcessingContext, sqlite_url: str
) -> None:
    ctx = processed
    job_id = new_job(ctx)
    aggregation.run_job(ctx, job_id, chunk_segments=2)
    reference = (job_row(sqlite_url, job_id), stored_estimates(ctx))
    forget_estimates(ctx)
    ctx = with_chunks(ctx, 2)
    job_id = new_job(ctx)
    queue = Recorder()
    assert aggregation.fan_out_job(ctx, queue, job_id) == "running"
    chunks = [kw for name, kw in queue.sent if name == AGGREGATE_CHUNK]
    assert [c["chunk_index"] for c in chunks] == list(range(n_chunks(sqlite_url, job_id)))
    assert len(chunks) > 2
    assert job_row(sqlite_url, job_id)[0] == "running"
    for chunk in reversed(chunks):
        assert aggregation.run_chunk(ctx, **chunk) == "succeeded"
    assert aggregation.run_chunk(ctx, **chunks[0]) == "done"  # a second delivery
    assert (job_row(sqlite_url, job_id), stored_estimates(ctx)) == reference


def test_the_in_process_worker_runs_the_chunks_on_its_threads(
    processed: ProcessingContext, sqlite_url: str, tmp_path: Path
) -> None:
    ctx = processed
    job_id = new_job(ctx)
    aggregation.run_job(ctx, job_id)
    reference = stored_estimates(ctx)
    forget_estimates(ctx)
    ctx = with_chunks(ctx, 3)
    worker = InProcessWorker(ctx, Settings.build(data_dir=tmp_path).schedule, threads=2)
    worker.start()
    try:
        job_id = aggregation.request_job(ctx.db, worker, None).job_id
        deadline = time.monotonic() + 120
        while job_row(sqlite_url, job_id)[0] != "succeeded":
            assert time.monotonic() < deadline, job_row(sqlite_url, job_id)
            time.sleep(0.1)
    finally:
        worker.stop()
    assert n_chunks(sqlite_url, job_id) > 1
    assert stored_estimates(ctx) == reference


def test_dirty_segments_are_sent_in_chunks(processed: ProcessingContext) -> None:
    ctx = with_chunks(processed, 4)
    with ctx.db.unit_of_work(write=False) as s:
        dirty = store_segments.dirty_ids(s)
    queue = Recorder()
    assert aggregation.fan_out_dirty(ctx, queue) == math.ceil(len(dirty) / 4)
    sent = [kw["segment_ids"] for name, kw in queue.sent if name == AGGREGATE_DIRTY_CHUNK]
    assert [i for chunk in sent for i in chunk] == dirty
    for chunk in sent:
        aggregation.aggregate_listed(ctx, chunk)
    with ctx.db.unit_of_work(write=False) as s:
        assert store_segments.count_dirty(s) == 0
