"""Faults survived, nothing lost or double-counted: real PostgreSQL, Redis and Celery workers.

- a worker SIGKILLed mid-task: every trip is processed once in effect, and the aggregates equal
  those of a run without the kill (the same trips processed in-process on SQLite);
- Redis stopped while trips are uploaded, then started again: every accepted trip is processed
  (the sweeper requeues what the lost broker held) and a canary job completes, i.e. the worker
  and the API's producer reconnected. The test runs its own redis-server on a free port, so that
  stopping it cannot disturb anything else using the shared Redis;
- a PostgreSQL backend killed mid-transaction (pg_terminate_backend from an event hook on the
  statement that writes): the upload is a 503 with Retry-After and no row, the worker's write
  leaves no partial results and its retry succeeds at once, the aggregation leaves no partial
  estimate;
- two beat instances and an operator's job aggregating at once: each segment is computed once,
  the result equals a sequential run, the next runs are no-ops;
- the same trip uploaded concurrently from many connections: one trip.
"""

from __future__ import annotations

import gzip
import hashlib
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.exc import OperationalError

from app.processing import aggregation
from app.processing import trips as processing_trips
from app.processing.context import ProcessingContext
from app.settings import Settings
from app.store import Database, migrate
from app.store import segments as store_segments
from app.store.codec import decode_f32
from app.store.models import SegmentEstimateRow

from .conftest import LiveServer, World
from .helpers import (
    GZIP,
    JSON,
    CeleryWorker,
    PrivateRedis,
    grid_roads,
    load_world,
    process_fleet,
    sql,
    upload_fleet,
    wait_for_job,
    wait_until,
)
from .tripdata import trip_bytes, trip_doc


def estimates(url: str) -> dict[str, dict[str, Any]]:
    db = Database(url)
    try:
        with db.unit_of_work(write=False) as s:
            return {
                e.segment_id: {
                    "n_trips": e.n_trips,
                    "n_sources": e.n_sources,
                    "n_devices": e.n_devices,
                    "grade_deg": decode_f32(e.grade_deg),
                    "n_obs": decode_f32(e.n_obs),
                }
                for e in s.scalars(sa.select(SegmentEstimateRow))
            }
    finally:
        db.dispose()


def reference_estimates(url: str, world: World) -> dict[str, Any]:
    """The world's trips processed and aggregated in-process, without any fault, with the
    settings of the workers under test (the DEM, k = 1, the default trimming)."""
    migrate.upgrade(url)
    db = Database(url)
    try:
        settings = Settings.build(
            database_url=url, dem=world.dem_path, min_devices=1, worker="none"
        )
        ctx = ProcessingContext.from_settings(settings, db)
        for trip_id in load_world(db, world):
            assert processing_trips.process_stored_trip(ctx, trip_id) == "processed"
        aggregation.aggregate_dirty(ctx)
    finally:
        db.dispose()
    return estimates(url)


def assert_same_estimates(got: dict[str, Any], expected: dict[str, Any]) -> None:
    assert sorted(got) == sorted(expected) and got
    for sid, e in expected.items():
        g = got[sid]
        assert (g["n_trips"], g["n_sources"], g["n_devices"]) == (
            e["n_trips"],
            e["n_sources"],
            e["n_devices"],
        ), sid
        np.testing.assert_array_equal(g["n_obs"], e["n_obs"])
        # the same passes in another order differ at most by float rounding
        np.testing.assert_allclose(g["grade_deg"], e["grade_deg"], atol=1e-4, equal_nan=True)


def all_processed_once(url: str, ids: list[str]) -> None:
    rows = sql(url, "SELECT trip_id, status, summary FROM trips")
    status = {r[0]: (r[1], r[2]) for r in rows}
    assert sorted(status) == sorted(ids)
    for trip_id in ids:
        st, summary = status[trip_id]
        assert st == "processed", (trip_id, st)
        n = sql(url, "SELECT count(*) FROM passes WHERE trip_id = :t", t=trip_id)[0][0]
        assert n == summary["passes"] > 0, trip_id
        assert (
            sql(url, "SELECT count(*) FROM trip_results WHERE trip_id = :t", t=trip_id)[0][0] == 1
        )


def settled(api: LiveServer) -> dict[str, Any] | None:
    with api.operator as op:
        s = op.get("/v1/admin/stats").json()
    counts = s["trips"]
    if counts["queued"] or counts["processing"] or s["dirty_segments"] or not s["estimates"]:
        return None
    return dict(s)


# --- 1. SIGKILL mid-task ---------------------------------------------------------------------


@pytest.mark.redis
@pytest.mark.celery
@pytest.mark.postgis
@pytest.mark.slow
@pytest.mark.timeout(400)
def test_sigkilled_worker_changes_nothing_in_the_aggregates(
    server_factory: Callable[..., LiveServer],
    pg_clean_url: str,
    redis_clean_url: str,
    small_world: World,
    tmp_path: Path,
    start_celery_worker: Callable[..., CeleryWorker],
) -> None:
    api = server_factory(pg_clean_url, worker="celery", redis_url=redis_clean_url, min_devices=1)
    victim = start_celery_worker(pg_clean_url, redis_clean_url, small_world, "victim", beat=False)
    _, ids = upload_fleet(api, small_world)
    engine = sa.create_engine(pg_clean_url)
    try:

        def processing() -> str | None:
            with engine.connect() as conn:
                return conn.execute(
                    sa.text("SELECT trip_id FROM trips WHERE status = 'processing'")
                ).scalar()

        deadline = time.monotonic() + 60
        killed = None
        while killed is None:  # poll tightly: the kill must land while the core computes
            killed = processing()
            assert time.monotonic() < deadline, victim.log()[-3000:]
            time.sleep(0.005)
    finally:
        engine.dispose()
    victim.kill()
    assert sql(pg_clean_url, "SELECT status FROM trips WHERE trip_id = :t", t=killed)[0][0] == (
        "processing"
    ), "the trip finished before the kill"
    assert sql(pg_clean_url, "SELECT count(*) FROM passes WHERE trip_id = :t", t=killed)[0][0] == 0
    rescuer = start_celery_worker(pg_clean_url, redis_clean_url, small_world, "rescuer")
    wait_until(lambda: settled(api), 180, "every trip processed and aggregated", rescuer.log)
    all_processed_once(pg_clean_url, ids)
    attempts = sql(pg_clean_url, "SELECT attempts FROM trips WHERE trip_id = :t", t=killed)[0][0]
    assert attempts >= 2
    reference = reference_estimates(f"sqlite:///{tmp_path / 'reference.db'}", small_world)
    assert_same_estimates(estimates(pg_clean_url), reference)


# --- 2. Redis down while uploading -----------------------------------------------------------


@pytest.mark.redis
@pytest.mark.celery
@pytest.mark.postgis
@pytest.mark.slow
@pytest.mark.timeout(400)
def test_trips_uploaded_while_redis_is_down_are_all_processed_after_it_returns(
    server_factory: Callable[..., LiveServer],
    pg_clean_url: str,
    private_redis: PrivateRedis,
    small_world: World,
    tmp_path: Path,
    start_celery_worker: Callable[..., CeleryWorker],
    caplog: pytest.LogCaptureFixture,
) -> None:
    api = server_factory(pg_clean_url, worker="celery", redis_url=private_redis.url, min_devices=1)
    worker = start_celery_worker(
        pg_clean_url, private_redis.url, small_world, "w", ROADGRADE_SWEEP_AGE_S="3"
    )
    with api.operator as op:
        assert (
            op.post(
                "/v1/admin/roads",
                content=small_world.roads_bytes,
                headers={"Content-Type": "application/geo+json"},
            ).status_code
            == 201
        )
    tokens = {p: api.new_device(p)[1] for p in sorted(set(small_world.device_of.values()))}

    def upload(path: Path) -> tuple[str, float]:
        trip_id = path.name.split(".")[0]
        t0 = time.monotonic()
        with api.client(tokens[small_world.device_of[trip_id]]) as dev:
            r = dev.post("/v1/trips", content=path.read_bytes(), headers=GZIP)
        assert r.status_code == 202, r.text
        return trip_id, time.monotonic() - t0

    first, _ = upload(small_world.trip_paths[0])
    with api.operator as op:
        wait_until(
            lambda: op.get(f"/v1/trips/{first}").json()["status"] == "processed",
            120,
            "the first trip",
            worker.log,
        )
    private_redis.stop()
    accepted_while_down = []
    for path in small_world.trip_paths[1:]:
        trip_id, seconds = upload(path)
        accepted_while_down.append(trip_id)
        assert seconds < 15, "an upload waited for the broker"
    # the raw trips are committed and queued; their messages could not be sent
    rows = sql(pg_clean_url, "SELECT trip_id, status FROM trips")
    assert {t: s for t, s in rows if t in accepted_while_down} == dict.fromkeys(
        accepted_while_down, "queued"
    )
    assert "could not enqueue" in caplog.text
    # the rate limiter fell back to its in-process buckets instead of failing the uploads
    assert "rate limiter: Redis unreachable" in caplog.text
    time.sleep(2)
    private_redis.start()  # empty: whatever the broker held is gone
    wait_until(lambda: settled(api), 240, "every accepted trip processed", worker.log)
    ids = [first, *accepted_while_down]
    all_processed_once(pg_clean_url, ids)
    assert "sweeper requeued" in worker.log()
    # the canary: a job through the API's producer, the broker and the worker
    with api.operator as op:
        job = op.post("/v1/admin/aggregations").json()
        done = wait_for_job(op, job["job_id"], worker.log)
        assert done["status"] == "succeeded" and done["n_done"] == done["n_segments"] > 0


# --- 3. a PostgreSQL backend killed mid-transaction -----------------------------------------


@contextmanager
def backend_killed_on(
    engine: sa.Engine, admin_url: str, statement_prefix: str
) -> Iterator[list[int]]:
    """Terminate (pg_terminate_backend) the backend of the first connection of `engine` that
    is about to run a statement starting with `statement_prefix`, right before it runs."""
    admin = sa.create_engine(admin_url, isolation_level="AUTOCOMMIT")
    killed: list[int] = []

    def kill(conn: Any, cursor: Any, statement: str, *_: Any) -> None:
        if killed or not statement.lstrip().upper().startswith(statement_prefix):
            return
        pid = conn.connection.dbapi_connection.info.backend_pid
        with admin.connect() as c:
            assert c.execute(sa.text("SELECT pg_terminate_backend(:p, 5000)"), {"p": pid}).scalar()
        killed.append(pid)

    event.listen(engine, "before_cursor_execute", kill)
    try:
        yield killed
    finally:
        event.remove(engine, "before_cursor_execute", kill)
        admin.dispose()


@pytest.mark.postgis
def test_upload_whose_backend_is_killed_is_a_503_without_a_row_then_a_clean_retry(
    server_factory: Callable[..., LiveServer], pg_clean_url: str
) -> None:
    srv = server_factory(pg_clean_url)
    _, token = srv.new_device()
    body = trip_bytes(trip_doc("killed-upload"))
    engine = srv.server.config.app.state.db.engine
    with (
        backend_killed_on(engine, pg_clean_url, "INSERT INTO TRIPS") as killed,
        srv.client(token) as dev,
    ):
        r = dev.post("/v1/trips", content=body, headers=JSON)
    assert killed, "the hook did not fire"
    assert r.status_code == 503 and r.headers["retry-after"] == "1", r.text
    assert sql(pg_clean_url, "SELECT count(*) FROM trips")[0][0] == 0
    with srv.client(token) as dev:
        again = dev.post("/v1/trips", content=body, headers=JSON)
        assert again.status_code == 202 and again.json()["duplicate"] is False
        assert dev.get("/v1/trips/killed-upload").json()["status"] == "queued"
    assert sql(pg_clean_url, "SELECT count(*) FROM trips")[0][0] == 1
    with httpx.Client(base_url=srv.url) as c:
        assert c.get("/healthz").status_code == 200


@pytest.mark.postgis
@pytest.mark.slow
def test_worker_write_whose_backend_is_killed_leaves_no_partial_result(
    server_factory: Callable[..., LiveServer], pg_clean_url: str, small_world: World
) -> None:
    srv = server_factory(pg_clean_url, min_devices=1, dem=small_world.dem_path)
    _, ids = upload_fleet(srv, small_world)
    ctx = ProcessingContext.from_settings(srv.settings)
    trip_id = ids[0]
    try:
        with (
            backend_killed_on(ctx.db.engine, pg_clean_url, "INSERT INTO PASSES") as killed,
            pytest.raises(OperationalError),  # what Celery retries (autoretry_for)
        ):
            processing_trips.process_stored_trip(ctx, trip_id)
        assert killed
        for table in ("passes", "trip_results", "trip_fingerprints"):
            n = sql(pg_clean_url, f"SELECT count(*) FROM {table} WHERE trip_id = :t", t=trip_id)
            assert n[0][0] == 0, table
        status, lease = sql(
            pg_clean_url, "SELECT status, lease_token FROM trips WHERE trip_id = :t", t=trip_id
        )[0]
        assert (status, lease) == ("queued", None)  # the lease was handed back
        assert sql(pg_clean_url, "SELECT count(*) FROM segments WHERE dirty")[0][0] == 0
        # the retry claims it at once (no waiting for a lease to run out) and completes
        assert processing_trips.process_stored_trip(ctx, trip_id) == "processed"
        summary = sql(pg_clean_url, "SELECT summary FROM trips WHERE trip_id = :t", t=trip_id)
        n = sql(pg_clean_url, "SELECT count(*) FROM passes WHERE trip_id = :t", t=trip_id)[0][0]
        assert n == summary[0][0]["passes"] > 0
        # the aggregation's write killed: no partial estimate, the segment stays dirty
        with ctx.db.unit_of_work(write=False) as s:
            dirty = store_segments.dirty_ids(s)
        assert dirty
        with (
            backend_killed_on(ctx.db.engine, pg_clean_url, "INSERT INTO SEGMENT_ESTIMATES"),
            pytest.raises(OperationalError),
        ):
            aggregation.aggregate_one(ctx, dirty[0])
        assert sql(pg_clean_url, "SELECT count(*) FROM segment_estimates")[0][0] == 0
        with ctx.db.unit_of_work(write=False) as s:
            assert dirty[0] in store_segments.dirty_ids(s)
        assert aggregation.aggregate_dirty(ctx).updated >= 1
        assert sql(pg_clean_url, "SELECT count(*) FROM segments WHERE dirty")[0][0] == 0
    finally:
        ctx.close()


# --- 4. two beats and a job aggregating at once ----------------------------------------------


@pytest.mark.postgis
@pytest.mark.slow
def test_two_beats_and_a_job_at_once_count_every_pass_once(
    server_factory: Callable[..., LiveServer],
    pg_clean_url: str,
    small_world: World,
    tmp_path: Path,
) -> None:
    srv = server_factory(pg_clean_url, min_devices=1, dem=small_world.dem_path)
    process_fleet(srv, small_world, aggregate=False)
    with srv.operator as op:
        job_id = op.post("/v1/admin/aggregations").json()["job_id"]
    # three "processes": separate engines, so separate connections and advisory locks
    contexts = [ProcessingContext.from_settings(srv.settings) for _ in range(3)]
    barrier = threading.Barrier(3)
    results: dict[str, Any] = {}

    def run(name: str, ctx: ProcessingContext) -> None:
        barrier.wait()
        if name == "job":
            results[name] = aggregation.run_job(ctx, job_id)
        else:
            results[name] = aggregation.aggregate_dirty(ctx)

    threads = [
        threading.Thread(target=run, args=(name, ctx))
        for name, ctx in zip(("beat-1", "beat-2", "job"), contexts, strict=True)
    ]
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join(120)
        n_estimates = sql(pg_clean_url, "SELECT count(*) FROM segment_estimates")[0][0]
        job = sql(pg_clean_url, "SELECT status, n_updated FROM aggregation_jobs")[0]
        assert results["job"] == "succeeded" and job[0] == "succeeded"
        # each segment was computed by exactly one of the three; the others skipped it
        updated = results["beat-1"].updated + results["beat-2"].updated + job[1]
        assert updated == n_estimates > 0
        assert sql(pg_clean_url, "SELECT count(*) FROM segments WHERE dirty")[0][0] == 0
        # the second run of each is a no-op
        assert aggregation.aggregate_dirty(contexts[0]).done == 0
        again = aggregation.aggregate_segments(
            contexts[1], [r[0] for r in sql(pg_clean_url, "SELECT segment_id FROM segments")]
        )
        assert again.updated == 0
    finally:
        for ctx in contexts:
            ctx.close()
    reference = reference_estimates(f"sqlite:///{tmp_path / 'ref.db'}", small_world)
    assert_same_estimates(estimates(pg_clean_url), reference)


@pytest.mark.postgis
def test_concurrent_identical_job_requests_make_one_job(
    server_factory: Callable[..., LiveServer], pg_clean_url: str
) -> None:
    srv = server_factory(pg_clean_url)
    srv.import_roads(grid_roads(3))

    def post() -> httpx.Response:
        with srv.operator as op:
            return op.post("/v1/admin/aggregations")

    answers = concurrently(8, post)
    assert {r.status_code for r in answers} == {202}
    assert len({r.json()["job_id"] for r in answers}) == 1
    assert sql(pg_clean_url, "SELECT count(*) FROM aggregation_jobs")[0][0] == 1


# --- 5. one trip uploaded concurrently -------------------------------------------------------


def concurrently(n: int, call: Callable[[], Any]) -> list[Any]:
    """`call` from n threads released at the same instant (each on its own connection)."""
    barrier = threading.Barrier(n)
    out: list[Any] = [None] * n

    def run(i: int) -> None:
        barrier.wait()
        out[i] = call()

    threads = [threading.Thread(target=run, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    return out


@pytest.mark.parametrize("db_kind", ["sqlite", pytest.param("postgis", marks=pytest.mark.postgis)])
def test_the_same_trip_uploaded_concurrently_is_one_trip(
    server_factory: Callable[..., LiveServer], request: pytest.FixtureRequest, db_kind: str
) -> None:
    url = request.getfixturevalue("sqlite_url" if db_kind == "sqlite" else "pg_clean_url")
    srv = server_factory(url)
    _, token = srv.new_device()
    body = trip_bytes(trip_doc("twice"), compress=True)

    def post() -> httpx.Response:
        with srv.client(token) as dev:
            return dev.post("/v1/trips", content=body, headers=GZIP)

    answers = concurrently(8, post)
    assert [r.status_code for r in answers] == [202] * 8, [r.text for r in answers]
    # exactly one upload stored (and enqueued) it; the others were told it is a duplicate
    assert sorted(r.json()["duplicate"] for r in answers) == [False] + [True] * 7
    assert sql(url, "SELECT count(*) FROM trips")[0][0] == 1
    # the same trip_id with other content, from two devices at once: one wins, one is 409
    _, other = srv.new_device("other")
    bodies = {
        token: trip_bytes(trip_doc("contested", seed=1), compress=True),
        other: trip_bytes(trip_doc("contested", seed=2), compress=True),
    }
    order = iter([token, other])
    lock = threading.Lock()

    def contest() -> tuple[str, int]:
        with lock:
            who = next(order)
        with srv.client(who) as dev:
            return who, dev.post("/v1/trips", content=bodies[who], headers=GZIP).status_code

    results = dict(concurrently(2, contest))
    assert sorted(results.values()) == [202, 409]
    winner = next(w for w, status in results.items() if status == 202)
    stored = sql(url, "SELECT raw_sha256 FROM trips WHERE trip_id = 'contested'")
    assert stored[0][0] == hashlib.sha256(gzip.decompress(bodies[winner])).hexdigest()
