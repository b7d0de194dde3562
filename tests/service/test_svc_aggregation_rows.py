"""The rows one segment's aggregation stores, on SQLite and on PostGIS, against a reference.

`aggregate_one` reads and writes with light Core statements and serialises the cached
features from the values it writes. The reference here is the store's generic path, run on
the same passes at the same time stamp: the ORM pass rows (`aggregation_input`), the core's
`aggregate_segment`, the ORM `save_estimate` and `features.refresh` (the features serialised
from the stored columns, the generic serialiser the reads fall back to). Every column of
`segment_estimates`, `segment_features` and (PostgreSQL) `map_lines` must be equal, bytes and
ETags included, for a first aggregation, a re-aggregation over an existing estimate, a
re-run with nothing changed, and a missing feature rebuilt.
"""

from __future__ import annotations

from typing import Any

import pytest
import sqlalchemy as sa
from sqlalchemy.orm import Session

from app.aggregation.segment import aggregate_segment
from app.processing import aggregation
from app.processing import trips as processing_trips
from app.processing.context import ProcessingContext
from app.settings import Settings
from app.store import Database
from app.store import segments as store_segments
from app.store.models import SegmentEstimateRow, SegmentFeatureRow, SegmentRow
from app.version import ALGORITHM_VERSION

from .conftest import World
from .helpers import load_world


@pytest.fixture
def ctx(db: Database, small_world: World) -> ProcessingContext:
    """The small world's trips processed (passes stored, segments dirty), nothing aggregated."""
    settings = Settings.build(
        database_url=db.url, dem=small_world.dem_path, min_devices=1, worker="none"
    )
    context = ProcessingContext.from_settings(settings, db)
    for trip_id in load_world(db, small_world):
        assert processing_trips.process_stored_trip(context, trip_id) == "processed"
    return context


def snapshot(session: Session) -> dict[str, dict[str, tuple[Any, ...]]]:
    """Every stored column of the aggregation's outputs, by table and segment."""
    tables: list[Any] = [SegmentEstimateRow.__table__, SegmentFeatureRow.__table__]
    if session.get_bind().dialect.name == "postgresql":
        tables.append(sa.table("map_lines", sa.column("segment_id")))
    out: dict[str, dict[str, tuple[Any, ...]]] = {}
    for table in tables:
        if table.name == "map_lines":
            rows = session.execute(sa.text("SELECT * FROM map_lines")).all()
        else:
            rows = session.execute(sa.select(*table.c)).all()
        out[table.name] = {
            row[0]: tuple(bytes(v) if isinstance(v, memoryview) else v for v in row) for row in rows
        }
    segments = session.execute(
        sa.select(
            SegmentRow.segment_id, SegmentRow.dirty, SegmentRow.dirty_gen, SegmentRow.clean_gen
        )
    ).all()
    out["segments"] = {row[0]: tuple(row) for row in segments}
    return out


def reference(
    ctx: ProcessingContext, segment_ids: list[str]
) -> dict[str, dict[str, tuple[Any, ...]]]:
    """What the generic path stores for `segment_ids`, at each stored estimate's time stamp
    (written in a transaction rolled back at the end: the database keeps what it had)."""
    session = ctx.db.session()
    try:
        stamps = dict(
            session.execute(
                sa.select(SegmentEstimateRow.segment_id, SegmentEstimateRow.updated_at)
            ).all()
        )
        for segment_id in segment_ids:
            seg = store_segments.get(session, segment_id)
            assert seg is not None
            light = store_segments.aggregation_input(
                session, segment_id, ALGORITHM_VERSION, with_arrays=False
            )
            inp = store_segments.aggregation_input(session, segment_id, ALGORITHM_VERSION)
            est = aggregate_segment(segment_id, seg.length_m, inp.passes, None, ctx.params)
            assert not isinstance(est, tuple)
            if est is None:
                assert segment_id not in stamps
                continue
            store_segments.save_estimate(
                session,
                est,
                n_devices=len(inp.devices),
                version=ALGORITHM_VERSION,
                digest=aggregation._digest(ctx, light),
                now=stamps[segment_id],
            )
            store_segments.clear_dirty(session, segment_id, seg.dirty_gen)
        session.flush()
        return snapshot(session)
    finally:
        session.rollback()
        session.close()


def stored(ctx: ProcessingContext) -> dict[str, dict[str, tuple[Any, ...]]]:
    with ctx.db.unit_of_work(write=False) as s:
        return snapshot(s)


def all_ids(ctx: ProcessingContext) -> list[str]:
    with ctx.db.unit_of_work(write=False) as s:
        return store_segments.all_ids(s)


@pytest.mark.slow
def test_aggregation_stores_what_the_generic_path_stores(ctx: ProcessingContext) -> None:
    ids = all_ids(ctx)
    first = aggregation.aggregate_segments(ctx, ids)
    assert first.updated >= 2 and first.missing == first.locked == 0
    after_first = stored(ctx)
    assert len(after_first["segment_features"]) == first.updated
    assert after_first == reference(ctx, ids)
    assert not any(dirty for _, dirty, _, _ in after_first["segments"].values())

    # nothing changed: not a byte moves (time stamps included)
    again = aggregation.aggregate_segments(ctx, ids)
    assert again.unchanged == first.updated and again.updated == 0
    assert stored(ctx) == after_first

    # a re-aggregation over existing estimates and features (the digests no longer match):
    # the UPDATE and the feature upsert give the generic path's rows
    with ctx.db.unit_of_work() as s:
        s.execute(sa.update(SegmentEstimateRow).values(input_digest="stale"))
        s.execute(sa.update(SegmentFeatureRow).values(input_digest="stale", etag="x"))
    with ctx.db.unit_of_work() as s:
        store_segments.mark_dirty(s, ids[: len(ids) // 2])
    redone = aggregation.aggregate_segments(ctx, ids)
    assert redone.updated == first.updated
    after_redo = stored(ctx)
    assert after_redo == reference(ctx, ids)
    assert not any(dirty for _, dirty, _, _ in after_redo["segments"].values())

    # a cached feature gone (a database migrated while this ran) is rebuilt, unchanged
    victim = sorted(after_redo["segment_features"])[0]
    with ctx.db.unit_of_work() as s:
        s.execute(sa.delete(SegmentFeatureRow).where(SegmentFeatureRow.segment_id == victim))
    rebuilt = aggregation.aggregate_segments(ctx, [victim])
    assert rebuilt.unchanged == 1
    after_rebuild = stored(ctx)
    built_at = list(SegmentFeatureRow.__table__.c.keys()).index("built_at")
    drop = lambda row: row[:built_at] + row[built_at + 1 :]  # noqa: E731
    assert drop(after_rebuild["segment_features"][victim]) == drop(
        after_redo["segment_features"][victim]
    )


@pytest.mark.postgis
def test_a_locked_or_unknown_segment_writes_nothing(pg_clean_url: str, small_world: World) -> None:
    db = Database(pg_clean_url)
    try:
        settings = Settings.build(
            database_url=db.url, dem=small_world.dem_path, min_devices=1, worker="none"
        )
        context = ProcessingContext.from_settings(settings, db)
        for trip_id in load_world(db, small_world, n_trips=2):
            processing_trips.process_stored_trip(context, trip_id)
        with db.unit_of_work(write=False) as s:
            dirty = store_segments.dirty_ids(s)
        assert dirty
        before = stored(context)
        with db.unit_of_work() as holder:
            assert store_segments.try_lock_segment(holder, dirty[0])
            assert aggregation.aggregate_one(context, dirty[0]) == "locked"
        assert aggregation.aggregate_one(context, "no-such-segment") == "missing"
        assert stored(context) == before
        assert aggregation.aggregate_one(context, dirty[0]) in ("updated", "empty")
    finally:
        db.dispose()
