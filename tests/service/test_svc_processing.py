"""app.processing with the real core on the simulator's world, on SQLite and on PostGIS."""

from __future__ import annotations

import threading
from dataclasses import replace
from datetime import timedelta
from typing import Any

import numpy as np
import orjson
import pytest
import sqlalchemy as sa

from app.aggregation.segment import aggregate_segment
from app.elevation import open_dem
from app.estimation.params import EstimationParams
from app.estimation.pipeline import estimate_trip
from app.processing import aggregation, sweep
from app.processing import trips as processing_trips
from app.processing.context import ProcessingConfig, ProcessingContext
from app.processing.decode import decode_upload
from app.processing.jobs import PROCESS_TRIP
from app.processing.roads import import_roads
from app.processing.uploads import accept_trip
from app.roads import build_network, roads_from_geojson
from app.settings import Settings
from app.store import Database, TripStatus, utcnow
from app.store import devices as store_devices
from app.store import segments as store_segments
from app.store import trips as store_trips
from app.store.models import PassRow, TripResultRow
from app.trips import load_trip
from app.trips.parse import TripLimits
from app.version import ALGORITHM_VERSION

from .conftest import World
from .helpers import load_world
from .tripdata import trip_bytes, trip_doc

PARAMS = EstimationParams(trim_m=200.0)


def make_ctx(db: Database, world: World, **overrides: Any) -> ProcessingContext:
    settings = Settings.build(database_url=db.url, dem=world.dem_path, min_devices=1)
    values: dict[str, Any] = {
        "params": PARAMS,
        "trip_limits": TripLimits(),
        "lease_s": 60.0,
        "max_attempts": 3,
    }
    values.update(overrides)
    return ProcessingContext(db, replace(ProcessingConfig.from_settings(settings), **values))


class Recorder:
    """A TaskQueue that records what would be sent (the sweeper's output under test)."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, dict[str, Any]]] = []

    def send(self, name: str, **kwargs: Any) -> None:
        self.sent.append((name, kwargs))


def n_rows(db: Database, model: Any, trip_id: str) -> int:
    with db.unit_of_work(write=False) as s:
        return int(
            s.scalar(sa.select(sa.func.count()).select_from(model).where(model.trip_id == trip_id))
        )


@pytest.mark.slow
def test_processing_is_idempotent_and_marks_segments_dirty(
    db: Database, small_world: World
) -> None:
    ctx = make_ctx(db, small_world)
    trip_id = load_world(db, small_world, n_trips=1)[0]
    assert processing_trips.process_stored_trip(ctx, trip_id) == "processed"
    with db.unit_of_work(write=False) as s:
        row = store_trips.get(s, trip_id)
        assert row is not None and row.status == "processed" and row.attempts == 1
        assert row.summary is not None and row.summary["segments_covered"] >= 1
        n_passes = store_trips.count_passes(s, trip_id)
        assert n_passes == row.summary["passes"] > 0
        dirty = store_segments.dirty_ids(s)
    assert len(dirty) == row.summary["segments_covered"]
    # a redelivered message: nothing to do
    assert processing_trips.process_stored_trip(ctx, trip_id) == "already_done"
    # an operator's reprocess: results replaced, never duplicated
    assert processing_trips.process_stored_trip(ctx, trip_id, force=True) == "processed"
    assert n_rows(db, PassRow, trip_id) == n_passes
    assert n_rows(db, TripResultRow, trip_id) == 1
    assert processing_trips.process_stored_trip(ctx, "no-such-trip") == "missing"


def test_a_trip_the_core_cannot_use_is_rejected_with_a_reason(
    db: Database, small_world: World
) -> None:
    ctx = make_ctx(db, small_world)
    import_roads(db, small_world.roads_bytes, "application/geo+json")
    upload = decode_upload(
        trip_bytes(trip_doc("flat")), "application/json", "identity", TripLimits()
    )
    with db.unit_of_work() as s:
        device_id = store_devices.create_device(s, "p", utcnow())[0].device_id
    accept_trip(db, device_id, upload, trip_bytes(trip_doc("flat"), compress=True))
    # 40 s at constant speed: no acceleration or braking to find the vehicle's forward axis
    assert processing_trips.process_stored_trip(ctx, "flat") == "rejected"
    with db.unit_of_work(write=False) as s:
        row = store_trips.get(s, "flat")
        assert row is not None and row.status == TripStatus.REJECTED
        assert row.reason and "forward axis" in row.reason
        assert row.summary is not None and row.summary["status"] == "rejected"
        assert store_trips.count_passes(s, "flat") == 0
        result = store_trips.get_result(s, "flat", ALGORITHM_VERSION)
        assert result is not None and result.status == "rejected"


@pytest.mark.slow
def test_service_estimates_equal_the_offline_pipeline(db: Database, small_world: World) -> None:
    ctx = make_ctx(db, small_world)
    trip_ids = load_world(db, small_world)
    for trip_id in trip_ids:
        assert processing_trips.process_stored_trip(ctx, trip_id) == "processed"
    stats = aggregation.aggregate_dirty(ctx)
    assert stats.updated >= 1 and stats.locked == 0
    # the same core, called directly on the files
    network = build_network(roads_from_geojson(orjson.loads(small_world.roads_bytes)))
    dem = open_dem(small_world.dem_path)
    passes = []
    for path in small_world.trip_paths:
        passes += estimate_trip(load_trip(path), network, dem, PARAMS).passes
    compared = 0
    with db.unit_of_work(write=False) as s:
        for seg in network.segments:
            expected = aggregate_segment(
                seg.segment_id,
                seg.length_m,
                [p for p in passes if p.segment_id == seg.segment_id],
                None,
                PARAMS,
            )
            stored = store_segments.get_published(s, seg.segment_id, 1)
            if expected is None:
                assert stored is None
                continue
            assert not isinstance(expected, tuple) and stored is not None
            got = stored.arrays()["grade_deg"]
            np.testing.assert_allclose(got, expected.grade_deg.astype(np.float32), atol=1e-4)
            assert stored.estimate.n_trips == expected.n_trips
            compared += 1
    assert compared >= 1
    # nothing changed: the next runs are no-ops
    assert aggregation.aggregate_dirty(ctx).done == 0
    again = aggregation.aggregate_segments(ctx, [s.segment_id for s in network.segments])
    assert again.updated == 0 and again.unchanged == compared


@pytest.mark.slow
@pytest.mark.postgis
def test_overlapping_aggregations_do_not_double_count(
    pg_clean_url: str, small_world: World
) -> None:
    db = Database(pg_clean_url)
    try:
        ctx = make_ctx(db, small_world)
        for trip_id in load_world(db, small_world):
            processing_trips.process_stored_trip(ctx, trip_id)
        with db.unit_of_work(write=False) as s:
            dirty = store_segments.dirty_ids(s)
        results: list[aggregation.AggregationStats] = []

        def run() -> None:
            results.append(aggregation.aggregate_segments(ctx, dirty))

        threads = [threading.Thread(target=run) for _ in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        with db.unit_of_work(write=False) as s:
            assert store_segments.count_dirty(s) == 0
            for seg_id in dirty:
                est = store_segments.get_estimate(s, seg_id)
                if est is None:
                    continue
                inp = store_segments.aggregation_input(s, seg_id, ALGORITHM_VERSION)
                assert est.n_trips == len({p.trip_id for p in inp.passes})
        # each segment was computed by exactly one of the runs; the others skipped it
        updated = sum(r.updated for r in results)
        with db.unit_of_work(write=False) as s:
            n_est = s.scalar(sa.text("SELECT count(*) FROM segment_estimates"))
        assert updated == n_est
    finally:
        db.dispose()


def test_sweeper_requeues_lost_and_abandoned_trips(db: Database, small_world: World) -> None:
    ctx = make_ctx(db, small_world, sweep_age_s=60.0)
    with db.unit_of_work() as s:
        device_id = store_devices.create_device(s, "p", utcnow())[0].device_id
    for name in ("lost", "abandoned", "fresh"):
        upload = decode_upload(
            trip_bytes(trip_doc(name)), "application/json", "identity", TripLimits()
        )
        accept_trip(db, device_id, upload, trip_bytes(trip_doc(name), compress=True))
    past = utcnow() - timedelta(minutes=10)
    with db.unit_of_work() as s:
        s.execute(sa.text("UPDATE trips SET updated_at = :t WHERE trip_id = 'lost'"), {"t": past})
        # a worker claimed this one and died: its lease has run out
        assert store_trips.claim(s, "abandoned", "x" * 32, past, past + timedelta(seconds=5))
    queue = Recorder()
    stats = sweep.sweep(ctx, queue)
    assert stats.trips_requeued == 2
    assert sorted(kw["trip_id"] for name, kw in queue.sent if name == PROCESS_TRIP) == [
        "abandoned",
        "lost",
    ]
    with db.unit_of_work(write=False) as s:
        abandoned = store_trips.get(s, "abandoned")
        assert abandoned is not None and abandoned.status == "queued"
        assert abandoned.lease_token is None
    # swept trips are not swept again before the age has passed once more
    assert sweep.sweep(ctx, Recorder()).trips_requeued == 0


def test_a_trip_that_keeps_failing_is_rejected(db: Database, small_world: World) -> None:
    ctx = make_ctx(db, small_world, max_attempts=2)
    with db.unit_of_work() as s:
        device_id = store_devices.create_device(s, "p", utcnow())[0].device_id
    upload = decode_upload(
        trip_bytes(trip_doc("poison")), "application/json", "identity", TripLimits()
    )
    accept_trip(db, device_id, upload, trip_bytes(trip_doc("poison"), compress=True))
    with db.unit_of_work() as s:
        s.execute(sa.text("UPDATE trips SET attempts = 2 WHERE trip_id = 'poison'"))
    assert processing_trips.process_stored_trip(ctx, "poison") == "gave_up"
    with db.unit_of_work(write=False) as s:
        row = store_trips.get(s, "poison")
        assert row is not None and row.status == "rejected" and "2 times" in (row.reason or "")
