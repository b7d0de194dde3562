"""The event-loop read path (`app.store.async_reads`) on real PostGIS: asyncpg gives the very
FeatureBytes of the synchronous SQLAlchemy reads, completes stale cache rows from the
columns, and turns a lost or unreachable server into DatabaseUnavailableError (a 503), never
another exception."""

from __future__ import annotations

import asyncio
from typing import Any

import numpy as np
import orjson
import pytest
import sqlalchemy as sa

from app.processing.roads import import_roads
from app.store import Database
from app.store import features as store_features
from app.store.async_reads import DatabaseUnavailableError, PublishedReads, asyncpg_dsn
from app.store.bbox import BBox

from .helpers import free_port, grid_roads, metre_estimate, save_estimates, sql

MIN_DEVICES = 3
BBOX = BBox(7.3995, 43.6995, 7.4035, 43.7035)


def _estimate(k: int, segment_id: str, length_m: float) -> tuple[Any, int]:
    n = int(length_m) + 1
    grade = [((k * 7 + i) % 13 - 6) * 0.37 for i in range(n)]
    est = metre_estimate(
        segment_id,
        length_m,
        np.asarray(grade),
        np.asarray(grade[::2]),
        spread_deg=0.25,
        n_obs=3.0,
        counts=(4, 2, 3),
        source_weights={"crh": 1.0},
    )
    return est, (2 if k % 5 == 0 else MIN_DEVICES)


@pytest.fixture
def published_db(pg_clean_url: str) -> str:
    db = Database(pg_clean_url)
    import_roads(db, orjson.dumps(grid_roads(4)), "application/geo+json")
    db.dispose()
    save_estimates(pg_clean_url, _estimate)
    return pg_clean_url


def _sync_reads(url: str, ids: list[str]) -> dict[str, Any]:
    db = Database(url)
    out: dict[str, Any] = {}
    with db.reading() as s:
        for seg_id in ids:
            out[seg_id] = store_features.published_feature(s, seg_id, min_devices=MIN_DEVICES)
        for profile in (False, True):
            after = None
            pages = []
            while True:
                items, after = store_features.published_features_in_bbox(
                    s, BBOX, min_devices=MIN_DEVICES, after=after, limit=4, with_profile=profile
                )
                pages.append(store_features.JoinedPage.of(items, after))
                if after is None:
                    break
            out[f"pages_{profile}"] = pages
    db.dispose()
    return out


async def _async_reads(url: str, ids: list[str]) -> tuple[dict[str, Any], bool]:
    reads = PublishedReads(Database(url))
    await reads.open(max_size=4)
    out: dict[str, Any] = {}
    try:
        for seg_id in ids:
            out[seg_id] = await reads.feature(seg_id, min_devices=MIN_DEVICES)
        for profile in (False, True):
            after = None
            pages = []
            while True:
                page = await reads.page(
                    BBOX, min_devices=MIN_DEVICES, after=after, limit=4, with_profile=profile
                )
                pages.append(page)
                after = page.next_cursor
                if after is None:
                    break
            out[f"pages_{profile}"] = pages
        return out, reads.on_event_loop
    finally:
        await reads.close()
        reads.db.dispose()


def test_asyncpg_reads_are_the_sync_reads_feature_for_feature(published_db: str) -> None:
    ids = [r[0] for r in sql(published_db, "SELECT segment_id FROM segments ORDER BY 1")]
    expected = _sync_reads(published_db, [*ids, "no-such-segment"])
    got, on_loop = asyncio.run(_async_reads(published_db, [*ids, "no-such-segment"]))
    assert on_loop
    assert got == expected
    assert got["no-such-segment"] is None
    assert sum(v is None for k, v in got.items() if not k.startswith("pages")) > 1  # hidden
    assert len(got["pages_True"]) > 1 and all(p.count for p in got["pages_True"])


def test_stale_cache_rows_are_serialised_from_the_columns(published_db: str) -> None:
    ids = [r[0] for r in sql(published_db, "SELECT segment_id FROM segments ORDER BY 1")]
    expected = _sync_reads(published_db, ids)
    engine = sa.create_engine(published_db)
    stale = "SELECT segment_id FROM segment_features ORDER BY segment_id LIMIT 8"
    gone = "SELECT segment_id FROM segment_features ORDER BY segment_id DESC LIMIT 5"
    with engine.begin() as conn:  # a third of the cache stale, a fifth gone
        conn.execute(
            sa.text(
                f"UPDATE segment_features SET input_digest = 'old' WHERE segment_id IN ({stale})"
            )
        )
        conn.execute(sa.text(f"DELETE FROM segment_features WHERE segment_id IN ({gone})"))
    engine.dispose()
    n_stale = "SELECT count(*) FROM segment_features WHERE input_digest = 'old'"
    assert sql(published_db, n_stale)[0][0] == 8
    got, _ = asyncio.run(_async_reads(published_db, ids))
    assert got == expected


def test_a_terminated_backend_is_reconnected_or_a_database_unavailable_error(
    published_db: str,
) -> None:
    seg_id = sql(published_db, "SELECT segment_id FROM segment_features LIMIT 1")[0][0]
    name = sa.make_url(published_db).database

    async def run() -> list[str]:
        reads = PublishedReads(Database(published_db))
        await reads.open(max_size=2)
        outcomes = []
        try:
            assert await reads.feature(seg_id, min_devices=0) is not None
            for _ in range(3):
                sql(
                    published_db,
                    "SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
                    "WHERE datname = :name AND pid <> pg_backend_pid()",
                    name=name,
                )
                try:
                    found = await reads.feature(seg_id, min_devices=0)
                    outcomes.append("ok" if found is not None else "missing")
                except DatabaseUnavailableError:
                    outcomes.append("unavailable")
            found = await reads.feature(seg_id, min_devices=0)
            outcomes.append("ok" if found is not None else "missing")
        finally:
            await reads.close()
            reads.db.dispose()
        return outcomes

    outcomes = asyncio.run(run())
    assert set(outcomes) <= {"ok", "unavailable"}, outcomes
    assert outcomes[-1] == "ok"  # the pool recovers on its own


def test_an_unreachable_server_is_a_database_unavailable_error(pg_url: str) -> None:
    url = sa.make_url(pg_url).set(host="127.0.0.1", port=free_port())
    reads = PublishedReads(Database(url.render_as_string(hide_password=False)))

    async def run() -> None:
        await reads.open(max_size=1)  # opens no connection yet
        try:
            with pytest.raises(DatabaseUnavailableError):
                await reads.feature("s", min_devices=0)
            with pytest.raises(DatabaseUnavailableError):
                await reads.page(BBOX, min_devices=0, after=None, limit=5, with_profile=True)
        finally:
            await reads.close()

    asyncio.run(run())
    assert asyncpg_dsn("postgresql+psycopg://u:p@h:5433/db?sslmode=require") == (
        "postgresql://u:p@h:5433/db?sslmode=require"
    )


def test_an_empty_bbox_page_over_asyncpg(published_db: str) -> None:
    async def run() -> Any:
        reads = PublishedReads(Database(published_db))
        await reads.open(max_size=1)
        try:
            return await reads.page(
                BBox(0.0, 0.0, 0.01, 0.01), min_devices=0, after=None, limit=5, with_profile=True
            )
        finally:
            await reads.close()
            reads.db.dispose()

    assert asyncio.run(run()) == store_features.JoinedPage.of([], None)


def test_reads_without_prepared_statement_cache(published_db: str) -> None:
    """ROADGRADE_READ_STATEMENT_CACHE=0 (behind a pooler in transaction mode): same answers."""
    seg_id = sql(published_db, "SELECT segment_id FROM segment_features ORDER BY 1 LIMIT 1")[0][0]
    expected = _sync_reads(published_db, [seg_id])

    async def run() -> tuple[Any, Any]:
        reads = PublishedReads(Database(published_db))
        await reads.open(max_size=2, statement_cache_size=0)
        try:
            one = await reads.feature(seg_id, min_devices=MIN_DEVICES)
            page = await reads.page(
                BBOX, min_devices=MIN_DEVICES, after=None, limit=4, with_profile=True
            )
            return one, page
        finally:
            await reads.close()
            reads.db.dispose()

    one, page = asyncio.run(run())
    assert one == expected[seg_id]
    assert page == expected["pages_True"][0]
