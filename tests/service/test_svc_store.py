"""Store tests, each run on SQLite and on PostGIS (the same models and migrations)."""

from __future__ import annotations

from datetime import timedelta

import numpy as np
import pytest
import shapely
import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy.exc import IntegrityError

from app.estimation.products import PassProduct, SegmentEstimate
from app.roads import build_network, roads_from_geojson
from app.store import Database, JobStatus, TripStatus, migrate, utcnow
from app.store import devices as store_devices
from app.store import jobs as store_jobs
from app.store import segments as store_segments
from app.store import trips as store_trips
from app.store.codec import decode_f32, decode_f64, encode_f32, encode_f64
from app.store.models import Base, PassRow, TripRow
from app.store.segments import BBox

from .helpers import grid_roads, metre_estimate


def import_grid(db: Database, n: int = 4) -> list[str]:
    network = build_network(roads_from_geojson(grid_roads(n)))
    now = utcnow()
    with db.unit_of_work() as s:
        imp = store_segments.add_import(s, "geojson", 2 * n, len(network.segments), now)
        store_segments.upsert_segments(s, network.segments, imp, now)
    return [seg.segment_id for seg in network.segments]


def add_device_and_trip(db: Database, trip_id: str = "t1", label: str = "p") -> str:
    now = utcnow()
    with db.unit_of_work() as s:
        device, _ = store_devices.create_device(s, label, now)
        store_trips.add(
            s,
            TripRow(
                trip_id=trip_id,
                device_id=device.device_id,
                reported_device_id="phone",
                vehicle_id=None,
                content_type="application/json",
                raw_gzip=b"\x1f\x8b",
                raw_sha256="0" * 64,
                raw_size_bytes=2,
                status=TripStatus.QUEUED,
                attempts=0,
                created_at=now,
                updated_at=now,
            ),
        )
        return device.device_id


def a_pass(trip_id: str, segment_id: str, n: int = 50) -> PassProduct:
    rng = np.random.default_rng(len(trip_id) + n)
    gyro = rng.normal(0, 1, n).astype(np.float32)
    gyro[3] = np.nan
    return PassProduct(
        trip_id=trip_id,
        source_id="phone|",
        segment_id=segment_id,
        direction=1,
        profile_i0=2,
        gyro_deg=gyro,
        time_s=np.arange(n, dtype=np.float32),
        moving_time_s=np.minimum(np.arange(n, dtype=np.float32), 20.0),
        indiv_deg=gyro + 0.5,
        anchor_i0=0,
        anchor_deg=np.full(n // 10, np.nan, dtype=np.float32),
        dem_grade_deg=np.zeros(n // 10, dtype=np.float32),
        similarity=np.ones(n // 10, dtype=np.float32),
        t_start_s=1.0,
        t_end_s=9.0,
    )


def result_fields(offset: float = 0.1) -> store_trips.ResultFields:
    return store_trips.ResultFields(
        status=TripStatus.PROCESSED,
        reason=None,
        source_id="phone|",
        offset_deg=offset,
        offset_method="elevation",
        summary={"status": "processed"},
    )


def an_estimate(segment_id: str, length_m: float, grade: float = 2.0) -> SegmentEstimate:
    n = max(int(length_m), 1)
    return metre_estimate(
        segment_id,
        length_m,
        np.full(n, grade),
        np.full(max(n // 2, 1), grade),
        spread_deg=0.1,
        n_obs=3,
        counts=(3, 3, 3),
        source_weights={"a": 1.0},
    )


# --- schema ---------------------------------------------------------------------------------


def test_migrations_match_the_models(db: Database) -> None:
    with db.engine.connect() as conn:
        ctx = MigrationContext.configure(
            conn, opts={"include_object": migrate.include_object_for(conn.dialect.name)}
        )
        assert compare_metadata(ctx, Base.metadata) == []


def test_downgrade_and_upgrade_again(db_url: str) -> None:
    migrate.downgrade(db_url, "base")
    engine = sa.create_engine(db_url)
    assert "trips" not in sa.inspect(engine).get_table_names()
    migrate.upgrade(db_url)
    assert "trips" in sa.inspect(engine).get_table_names()
    engine.dispose()


@pytest.mark.postgis
def test_postgis_geometry_column_and_gist_index(pg_clean_url: str) -> None:
    engine = sa.create_engine(pg_clean_url)
    with engine.connect() as conn:
        coltype = conn.execute(
            sa.text("SELECT type, srid FROM geometry_columns WHERE f_table_name = 'segments'")
        ).one()
        assert tuple(coltype) == ("LINESTRING", 4326)
        indexdef = conn.execute(
            sa.text("SELECT indexdef FROM pg_indexes WHERE indexname = 'ix_segments_geom'")
        ).scalar_one()
        assert "USING gist" in indexdef
    engine.dispose()


def test_sqlite_pragmas(sqlite_url: str) -> None:
    db = Database(sqlite_url)
    with db.engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA synchronous").scalar() == 2  # FULL
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 30000
    db.dispose()


# --- codec ----------------------------------------------------------------------------------


def test_codec_round_trip_keeps_nan_and_is_compact() -> None:
    a = np.linspace(-3, 3, 5000).astype(np.float32)
    a[100:900] = np.nan
    blob = encode_f32(a)
    assert len(blob) < a.nbytes
    b = decode_f32(blob)
    assert b.dtype == np.float32
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_array_equal(a[~np.isnan(a)], b[~np.isnan(b)])
    assert decode_f32(encode_f32(np.empty(0))).size == 0
    xy = np.array([[7.1, 43.2], [7.2, 43.3], [7.3, 43.4]])
    np.testing.assert_array_equal(decode_f64(encode_f64(xy), columns=2), xy)


# --- devices --------------------------------------------------------------------------------


def test_device_token_is_hashed_found_and_revocable(db: Database) -> None:
    with db.unit_of_work() as s:
        device, token = store_devices.create_device(s, "phone", utcnow())
        device_id = device.device_id
    with db.unit_of_work() as s:
        stored = store_devices.get(s, device_id)
        assert stored is not None and token not in stored.token_hash
        assert stored.token_hash == store_devices.hash_token(token)
        found = store_devices.find_by_token(s, token)
        assert found is not None and found.device_id == device_id
        assert store_devices.find_by_token(s, token + "x") is None
        store_devices.revoke(s, device_id, utcnow())
    with db.unit_of_work() as s:
        assert store_devices.find_by_token(s, token) is None


# --- trips ----------------------------------------------------------------------------------


def test_duplicate_trip_id_is_refused_by_the_database(db: Database) -> None:
    add_device_and_trip(db, "t1")
    with pytest.raises(IntegrityError):
        add_device_and_trip(db, "t1", label="other")


def test_only_one_of_two_claims_wins(db: Database) -> None:
    add_device_and_trip(db)
    now = utcnow()
    until = now + timedelta(minutes=5)
    with db.unit_of_work() as s:
        assert store_trips.claim(s, "t1", "a" * 32, now, until)
    with db.unit_of_work() as s:
        assert not store_trips.claim(s, "t1", "b" * 32, now, until)
    # the loser cannot finish; the winner can
    with db.unit_of_work() as s:
        assert not store_trips.finish(
            s,
            "t1",
            "b" * 32,
            status="processed",
            reason=None,
            summary={},
            algorithm_version="v",
            now=now,
        )
        assert store_trips.finish(
            s,
            "t1",
            "a" * 32,
            status="processed",
            reason=None,
            summary={"x": 1},
            algorithm_version="v",
            now=now,
        )
    with db.unit_of_work() as s:
        row = store_trips.get(s, "t1")
        assert row is not None
        assert (row.status, row.attempts, row.lease_token, row.summary) == (
            "processed",
            1,
            None,
            {"x": 1},
        )


def test_expired_lease_can_be_taken_over_and_is_swept(db: Database) -> None:
    add_device_and_trip(db)
    now = utcnow()
    with db.unit_of_work() as s:
        assert store_trips.claim(s, "t1", "a" * 32, now, now + timedelta(seconds=1))
    later = now + timedelta(seconds=2)
    with db.unit_of_work() as s:
        assert store_trips.stale_trip_ids(s, later, later - timedelta(hours=1), 10) == ["t1"]
        assert store_trips.stale_trip_ids(s, now, now - timedelta(hours=1), 10) == []
        assert store_trips.claim(s, "t1", "b" * 32, later, later + timedelta(minutes=1))
    with db.unit_of_work() as s:
        row = store_trips.get(s, "t1")
        assert row is not None and row.attempts == 2 and row.lease_token == "b" * 32


def test_queued_trip_is_stale_only_after_the_age(db: Database) -> None:
    add_device_and_trip(db)
    now = utcnow()
    with db.unit_of_work() as s:
        assert store_trips.stale_trip_ids(s, now, now - timedelta(minutes=5), 10) == []
        assert store_trips.stale_trip_ids(s, now, now + timedelta(seconds=1), 10) == ["t1"]


def test_results_are_replaced_not_duplicated(db: Database) -> None:
    segs = import_grid(db)
    add_device_and_trip(db)
    now = utcnow()
    with db.unit_of_work() as s:
        changed = store_trips.replace_results(
            s, "t1", "v1", result_fields(), [a_pass("t1", segs[0]), a_pass("t1", segs[1])], now
        )
        assert changed == {segs[0], segs[1]}
    with db.unit_of_work() as s:
        changed = store_trips.replace_results(
            s, "t1", "v1", result_fields(0.2), [a_pass("t1", segs[1]), a_pass("t1", segs[2])], now
        )
        assert changed == {segs[0], segs[1], segs[2]}
        # another algorithm version is kept apart
        store_trips.replace_results(s, "t1", "v2", result_fields(), [a_pass("t1", segs[0])], now)
    with db.unit_of_work() as s:
        assert store_trips.count_passes(s, "t1", "v1") == 2
        assert store_trips.count_passes(s, "t1", "v2") == 1
        result = store_trips.get_result(s, "t1", "v1")
        assert result is not None and result.offset_deg == pytest.approx(0.2)
        rows = s.scalars(sa.select(PassRow).where(PassRow.algorithm_version == "v1")).all()
        assert sorted(r.segment_id for r in rows) == sorted([segs[1], segs[2]])
        back = store_trips.row_to_pass(rows[0])
        original = a_pass("t1", rows[0].segment_id)
        np.testing.assert_array_equal(back.gyro_deg, original.gyro_deg)
        assert back.profile_i0 == 2 and back.time_s.dtype == np.float32
        assert back.moving_time_s is not None and original.moving_time_s is not None
        np.testing.assert_array_equal(back.moving_time_s, original.moving_time_s)


def test_a_pass_without_moving_time_is_stored_and_read_without_it(db: Database) -> None:
    """Passes stored before the moving time existed (NULL) come back without it, so their
    drift stays linear in distance (`drift_corrected_pass`)."""
    segs = import_grid(db)
    add_device_and_trip(db)
    old = a_pass("t1", segs[0])
    old.moving_time_s = None
    with db.unit_of_work() as s:
        store_trips.replace_results(s, "t1", "v1", result_fields(), [old], utcnow())
    with db.unit_of_work() as s:
        (back,) = store_segments.aggregation_input(s, segs[0], "v1").passes
        assert back.moving_time_s is None
        np.testing.assert_array_equal(back.time_s, old.time_s)


def test_aggregation_input_reads_processed_passes_with_offsets(db: Database) -> None:
    segs = import_grid(db)
    device_id = add_device_and_trip(db)
    with db.unit_of_work() as s:
        store_trips.replace_results(
            s, "t1", "v1", result_fields(0.25), [a_pass("t1", segs[0])], utcnow()
        )
    with db.unit_of_work() as s:
        inp = store_segments.aggregation_input(s, segs[0], "v1")
        assert len(inp.passes) == 1 and inp.offsets_deg == {"t1": 0.25}
        moving = inp.passes[0].moving_time_s
        assert moving is not None and float(moving.max()) == pytest.approx(20.0)
        assert inp.devices == {device_id}
        assert store_segments.aggregation_input(s, segs[0], "v2").passes == []
        assert store_segments.aggregation_input(s, segs[1], "v1").passes == []


# --- segments -------------------------------------------------------------------------------


def test_segment_import_is_idempotent_and_geometry_exact(db: Database) -> None:
    ids = import_grid(db)
    assert len(ids) == len(set(ids)) > 8
    network = build_network(roads_from_geojson(grid_roads()))
    now = utcnow()
    with db.unit_of_work() as s:
        imp = store_segments.add_import(s, "geojson", 8, len(network.segments), now)
        n_new, n_updated = store_segments.upsert_segments(s, network.segments, imp, now)
        assert (n_new, n_updated) == (0, len(ids))
        assert store_segments.count_dirty(s) == 0  # same geometry: nothing to recompute
    with db.unit_of_work() as s:
        rows = list(store_segments.network_rows(s))
        assert store_segments.network_revision(s) == imp.import_id
    by_id = {seg.segment_id: seg for seg in network.segments}
    for seg_id, road_id, coords, oneway, _props in rows:
        np.testing.assert_array_equal(coords, by_id[seg_id].coords_lonlat)
        assert road_id == by_id[seg_id].road_id and oneway == by_id[seg_id].oneway
    rebuilt = type(network).from_segments(rows)
    assert sorted(s.segment_id for s in rebuilt.segments) == sorted(ids)


def test_dirty_generation_survives_a_concurrent_change(db: Database) -> None:
    ids = import_grid(db)
    with db.unit_of_work() as s:
        store_segments.mark_dirty(s, ids[:2])
    with db.unit_of_work() as s:
        seg = store_segments.get(s, ids[0])
        assert seg is not None
        gen = seg.dirty_gen
        # a pass lands while the aggregation (which read `gen`) is running
        store_segments.mark_dirty(s, [ids[0]])
        store_segments.clear_dirty(s, ids[0], gen)
        store_segments.clear_dirty(s, ids[1], 1)
    with db.unit_of_work() as s:
        assert store_segments.dirty_ids(s) == [ids[0]]


def test_bbox_query_pages_and_applies_k_anonymity(db: Database) -> None:
    ids = import_grid(db, n=5)
    with db.unit_of_work() as s:
        lengths = {i: store_segments.get(s, i).length_m for i in ids}  # type: ignore[union-attr]
        for k, seg_id in enumerate(ids):
            est = an_estimate(seg_id, lengths[seg_id])
            store_segments.save_estimate(
                s, est, n_devices=3 if k % 4 else 1, version="v", digest="d", now=utcnow()
            )
    published = sorted(i for k, i in enumerate(ids) if k % 4)
    everything = BBox(7.3, 43.6, 7.5, 43.8)
    with db.unit_of_work(write=False) as s:
        got: list[str] = []
        cursor = None
        while True:
            page, cursor = store_segments.published_in_bbox(
                s, everything, min_devices=3, after=cursor, limit=4
            )
            got += [p.segment.segment_id for p in page]
            if cursor is None:
                break
        assert got == published
        # a small box around the south-west corner: only segments that touch it
        corner = BBox(7.3999, 43.6999, 7.4002, 43.7002)
        page, _ = store_segments.published_in_bbox(s, corner, min_devices=1, after=None, limit=50)
        box = shapely.box(corner.min_lon, corner.min_lat, corner.max_lon, corner.max_lat)
        for p in page:
            assert shapely.intersects(p.segment.geom, box)
        assert 1 <= len(page) <= 2
        assert store_segments.get_published(s, ids[0], 3) is None
        assert store_segments.get_published(s, ids[1], 3) is not None
        assert store_segments.estimate_counts(s, 3) == (len(ids), len(published))


def test_bbox_excludes_diagonal_line_whose_box_overlaps(db: Database) -> None:
    """The exact line/box test: a diagonal's bounding box overlaps, the line does not."""
    doc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"id": "diag"},
                "geometry": {"type": "LineString", "coordinates": [[7.40, 43.70], [7.41, 43.71]]},
            }
        ],
    }
    network = build_network(roads_from_geojson(doc))
    now = utcnow()
    with db.unit_of_work() as s:
        imp = store_segments.add_import(s, "geojson", 1, 1, now)
        store_segments.upsert_segments(s, network.segments, imp, now)
        seg = network.segments[0]
        store_segments.save_estimate(
            s,
            an_estimate(seg.segment_id, seg.length_m),
            n_devices=5,
            version="v",
            digest="d",
            now=now,
        )
    with db.unit_of_work(write=False) as s:
        off_line = BBox(7.4085, 43.7000, 7.4095, 43.7010)  # south-east corner of the box
        assert (
            store_segments.published_in_bbox(s, off_line, min_devices=1, after=None, limit=10)[0]
            == []
        )
        on_line = BBox(7.4045, 43.7045, 7.4055, 43.7055)
        assert (
            len(
                store_segments.published_in_bbox(s, on_line, min_devices=1, after=None, limit=10)[0]
            )
            == 1
        )


@pytest.mark.postgis
def test_advisory_lock_lets_one_aggregation_per_segment(pg_clean_url: str) -> None:
    db = Database(pg_clean_url)
    ids = import_grid(db)
    first = db.session()
    second = db.session()
    try:
        assert store_segments.try_lock_segment(first, ids[0])
        assert not store_segments.try_lock_segment(second, ids[0])
        assert store_segments.try_lock_segment(second, ids[1])
        first.rollback()  # transaction ends: the lock is released
        assert store_segments.try_lock_segment(second, ids[0])
    finally:
        first.close()
        second.close()
        db.dispose()


# --- jobs -----------------------------------------------------------------------------------


def test_job_state_machine_and_scope(db: Database) -> None:
    assert store_jobs.scope_key(["b", "a", "a"]) == store_jobs.scope_key(["a", "b"])
    assert store_jobs.scope_key(None) == "all"
    now = utcnow()
    with db.unit_of_work() as s:
        job = store_jobs.create(s, ["a", "b"], 2, now)
        job_id = job.job_id
    with db.unit_of_work() as s:
        assert store_jobs.find_active(s, store_jobs.scope_key(["b", "a"])).job_id == job_id  # type: ignore[union-attr]
        assert store_jobs.start(s, job_id, now, now + timedelta(minutes=1))
        assert not store_jobs.start(s, job_id, now, now + timedelta(minutes=1))
    with db.unit_of_work() as s:
        later = now + timedelta(minutes=2)
        assert store_jobs.stale_job_ids(s, later, now - timedelta(hours=1)) == [job_id]
        store_jobs.finish(s, job_id, JobStatus.SUCCEEDED, later)
    with db.unit_of_work() as s:
        job2 = store_jobs.get(s, job_id)
        assert job2 is not None and job2.status == "succeeded" and job2.finished_at is not None
        assert store_jobs.find_active(s, store_jobs.scope_key(["a", "b"])) is None
