"""The read memo on real PostGIS: the triggers of migration 0008 notify every change to what
the public reads return, the listener drops what a notification concerns, and a lost listener
means reads from the database (never a stale answer), until it is back."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable
from typing import Any

import numpy as np
import orjson
import psycopg
import pytest
import sqlalchemy as sa

from app.processing.roads import import_roads
from app.store import Database
from app.store import features as store_features
from app.store.async_reads import (
    CHANNEL,
    LISTENER_APPLICATION_NAME,
    DatabaseUnavailableError,
    PublishedReads,
)
from app.store.bbox import BBox

from .helpers import grid_roads, metre_estimate, save_estimates, sql

MIN_DEVICES = 3
BBOX = BBox(7.3995, 43.6995, 7.4035, 43.7035)
WAIT_S = 10.0


def _estimates(offset_deg: float) -> Callable[[int, str, float], tuple[Any, int]]:
    def estimate(k: int, segment_id: str, length_m: float) -> tuple[Any, int]:
        n = int(length_m) + 1
        grade = np.asarray([((k * 7 + i) % 13 - 6) * 0.37 + offset_deg for i in range(n)])
        est = metre_estimate(
            segment_id,
            length_m,
            grade,
            grade[::2],
            spread_deg=0.25,
            n_obs=3.0,
            counts=(4, 2, 3),
            source_weights={"crh": 1.0},
        )
        return est, MIN_DEVICES

    return estimate


@pytest.fixture
def published_db(pg_clean_url: str) -> str:
    db = Database(pg_clean_url)
    import_roads(db, orjson.dumps(grid_roads(4)), "application/geo+json")
    db.dispose()
    save_estimates(pg_clean_url, _estimates(0.0))
    return pg_clean_url


def _sync_feature(url: str, segment_id: str) -> store_features.FeatureBytes | None:
    db = Database(url)
    with db.reading() as s:
        found = store_features.published_feature(s, segment_id, min_devices=MIN_DEVICES)
    db.dispose()
    return found


def _sync_page(url: str) -> store_features.JoinedPage:
    db = Database(url)
    with db.reading() as s:
        items, after = store_features.published_features_in_bbox(
            s, BBOX, min_devices=MIN_DEVICES, after=None, limit=50, with_profile=True
        )
    db.dispose()
    return store_features.JoinedPage.of(items, after)


async def _until(predicate: Callable[[], Awaitable[bool]], what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not await predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {WAIT_S} s: {what}")
        await asyncio.sleep(0.02)


async def _with_memo(url: str, body: Callable[[PublishedReads], Awaitable[Any]]) -> Any:
    reads = PublishedReads(Database(url))
    await reads.open(max_size=2, memo_bytes=1_000_000, memo_ttl_s=60.0)
    try:
        assert reads.memo is not None and reads.memo.listening
        return await body(reads)
    finally:
        await reads.close()
        reads.db.dispose()


def _first_id(url: str) -> str:
    return sql(url, "SELECT segment_id FROM segment_features ORDER BY 1 LIMIT 1")[0][0]


def test_a_kept_answer_is_replaced_once_aggregation_writes_the_segment(published_db: str) -> None:
    seg_id = _first_id(published_db)
    before_feature, before_page = _sync_feature(published_db, seg_id), _sync_page(published_db)

    async def run(reads: PublishedReads) -> None:
        assert reads.memo is not None
        one = await reads.feature(seg_id, min_devices=MIN_DEVICES)
        page = await reads.page(
            BBOX, min_devices=MIN_DEVICES, after=None, limit=50, with_profile=True
        )
        assert (one, page) == (before_feature, before_page)
        hits = reads.memo.stats.hits
        assert await reads.feature(seg_id, min_devices=MIN_DEVICES) == one
        assert (
            await reads.page(BBOX, min_devices=MIN_DEVICES, after=None, limit=50, with_profile=True)
            == page
        )
        assert reads.memo.stats.hits == hits + 2  # both served from the memo

        # the aggregation rewrites every estimate and its features (another connection)
        await asyncio.to_thread(save_estimates, published_db, _estimates(0.5))
        after_feature = await asyncio.to_thread(_sync_feature, published_db, seg_id)
        after_page = await asyncio.to_thread(_sync_page, published_db)
        assert after_feature != before_feature and after_page != before_page

        async def fresh() -> bool:
            got = await reads.feature(seg_id, min_devices=MIN_DEVICES)
            pg = await reads.page(
                BBOX, min_devices=MIN_DEVICES, after=None, limit=50, with_profile=True
            )
            assert got in (before_feature, after_feature) and pg in (before_page, after_page)
            return got == after_feature and pg == after_page

        await _until(fresh, "the memo serves the new bytes")
        assert reads.memo.stats.invalidations >= 1

    asyncio.run(_with_memo(published_db, run))


def test_plain_sql_that_unpublishes_a_segment_is_seen(published_db: str) -> None:
    seg_id = _first_id(published_db)

    async def run(reads: PublishedReads) -> None:
        assert await reads.feature(seg_id, min_devices=MIN_DEVICES) is not None
        await asyncio.to_thread(
            sql,
            published_db,
            "UPDATE segment_estimates SET n_devices = 1 WHERE segment_id = :s",
            s=seg_id,
        )

        async def hidden() -> bool:
            return await reads.feature(seg_id, min_devices=MIN_DEVICES) is None

        await _until(hidden, "a segment below the device threshold is hidden")

    asyncio.run(_with_memo(published_db, run))


def test_a_rolled_back_write_notifies_nobody_and_a_committed_one_once(published_db: str) -> None:
    seg_id = _first_id(published_db)

    async def run(reads: PublishedReads) -> None:
        assert reads.memo is not None
        await reads.feature(seg_id, min_devices=MIN_DEVICES)
        before = reads.memo.stats.invalidations

        def writes() -> None:
            engine = sa.create_engine(published_db)
            with engine.connect() as conn:
                conn.execute(sa.text("UPDATE segment_features SET built_at = now()"))
                conn.rollback()
                # one statement over every row: one notification
                conn.execute(sa.text("UPDATE segment_estimates SET n_trips = n_trips"))
                conn.commit()
            engine.dispose()

        await asyncio.to_thread(writes)

        async def notified() -> bool:
            return reads.memo is not None and reads.memo.stats.invalidations > before

        await _until(notified, "the committed statement's notification")
        await asyncio.sleep(0.2)  # nothing else arrives
        assert reads.memo.stats.invalidations == before + 1
        assert await reads.feature(seg_id, min_devices=MIN_DEVICES) == await asyncio.to_thread(
            _sync_feature, published_db, seg_id
        )

    asyncio.run(_with_memo(published_db, run))


def test_a_lost_listener_empties_the_memo_and_comes_back(published_db: str) -> None:
    seg_id = _first_id(published_db)
    expected = _sync_feature(published_db, seg_id)

    async def run(reads: PublishedReads) -> None:
        memo = reads.memo
        assert memo is not None
        assert await reads.feature(seg_id, min_devices=MIN_DEVICES) == expected
        assert memo.size_bytes > 0
        (killed,) = await asyncio.to_thread(
            sql,
            published_db,
            "SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
            "WHERE application_name = :name AND datname = current_database()",
            name=LISTENER_APPLICATION_NAME,
        )
        assert killed[0] is True

        async def lost() -> bool:
            return not memo.listening

        await _until(lost, "the listener notices its connection is gone")
        assert memo.size_bytes == 0
        # meanwhile reads go to the database and nothing is kept
        assert await reads.feature(seg_id, min_devices=MIN_DEVICES) == expected
        assert memo.size_bytes == 0 or memo.listening

        async def back() -> bool:
            return memo.listening

        await _until(back, "the listener connects again")
        assert await reads.feature(seg_id, min_devices=MIN_DEVICES) == expected

    asyncio.run(_with_memo(published_db, run))


def test_the_triggers_notify_ids_or_everything(published_db: str) -> None:
    """One notification per statement: the ids it touched as a JSON array, or "*" when they
    would not fit a payload, and after a TRUNCATE."""
    url = sa.make_url(published_db).set(drivername="postgresql")
    with psycopg.connect(url.render_as_string(hide_password=False), autocommit=True) as listen:
        listen.execute(f"LISTEN {CHANNEL}")
        ids = [r[0] for r in sql(published_db, "SELECT segment_id FROM segments ORDER BY 1")]
        sql(
            published_db,
            "UPDATE segment_features SET built_at = now() WHERE segment_id = :s",
            s=ids[0],
        )
        sql(
            published_db,
            "DELETE FROM segment_features WHERE segment_id IN (:a, :b)",
            a=ids[1],
            b=ids[2],
        )
        # ~120 new segments with ids of ~115 characters: ~14 KB of ids, beyond a payload
        columns = (
            "road_id, length_m, oneway, properties, geom, min_lon, min_lat, max_lon, max_lat, "
            "import_id, dirty, dirty_gen, clean_gen, updated_at"
        )
        sql(
            published_db,
            f"INSERT INTO segments (segment_id, {columns}) "
            f"SELECT repeat('x', 100) || '-' || g || '-' || segment_id, {columns} "
            "FROM segments, generate_series(1, 5) AS g",
        )
        sql(published_db, "TRUNCATE segment_features")
        got = [n.payload for n in listen.notifies(timeout=2.0, stop_after=4)]
    assert [orjson.loads(p) for p in got[:2]] == [[ids[0]], sorted([ids[1], ids[2]])]
    assert got[2:] == ["*", "*"]


def test_the_api_serves_from_its_memo_and_reports_it(
    published_db: str, server_factory: Callable[..., Any]
) -> None:
    """Through HTTP: the second read of a segment and of a page is a memo hit (the operator's
    `/v1/admin/stats` says so), the bytes are the database's, and an aggregation's write is
    served once its notification has arrived; the memo off (`read_memo_mb=0`) reports none."""
    import httpx

    from .conftest import OPERATOR_TOKEN

    seg_id = _first_id(published_db)
    srv = server_factory(published_db, min_devices=MIN_DEVICES, read_memo_mb=64)
    auth = {"Authorization": f"Bearer {OPERATOR_TOKEN}"}
    bbox = f"{BBOX.min_lon},{BBOX.min_lat},{BBOX.max_lon},{BBOX.max_lat}"
    with httpx.Client(base_url=srv.url, timeout=10) as c:
        memo0 = c.get("/v1/admin/stats", headers=auth).json()["read_memo"]
        assert memo0["listening"] is True
        first = c.get(f"/v1/segments/{seg_id}")
        page = c.get(f"/v1/segments?bbox={bbox}&profile=true")
        assert first.status_code == page.status_code == 200
        assert c.get(f"/v1/segments/{seg_id}").content == first.content
        assert c.get(f"/v1/segments?bbox={bbox}&profile=true").content == page.content
        memo1 = c.get("/v1/admin/stats", headers=auth).json()["read_memo"]
        assert memo1["hits"] - memo0["hits"] == 2
        # a kept page is rendered once for its URL: another Host header or another order of
        # the query is the same page, with its own links every time
        for _ in range(2):
            other = c.get(
                f"/v1/segments?profile=true&bbox={bbox}", headers={"Host": "maps.example"}
            )
            links = other.json()["links"]
            assert links[0]["href"] == f"http://maps.example/v1/segments?profile=true&bbox={bbox}"
            assert other.json()["features"] == page.json()["features"]
        assert c.get(f"/v1/segments?bbox={bbox}&profile=true").content == page.content
        assert page.json()["links"][0]["href"] == f"{srv.url}/v1/segments?bbox={bbox}&profile=true"
        limited = c.get(f"/v1/segments?bbox={bbox}&profile=true&limit=1")
        assert limited.json()["features"] == page.json()["features"][:1]
        nxt = limited.json()["links"][1]["href"]
        assert "cursor=" in nxt and "limit=1" in nxt
        assert c.get(f"/v1/segments?bbox={bbox}&profile=true&limit=1").content == limited.content
        assert first.content == _sync_feature(published_db, seg_id).body  # type: ignore[union-attr]

        save_estimates(published_db, _estimates(0.5))
        expected = _sync_feature(published_db, seg_id)
        assert expected is not None and expected.body != first.content
        deadline = time.monotonic() + WAIT_S
        while (body := c.get(f"/v1/segments/{seg_id}").content) != expected.body:
            assert body == first.content
            assert time.monotonic() < deadline, "the memo kept the old answer"
            time.sleep(0.02)
        assert c.get(f"/v1/segments?bbox={bbox}&profile=true").content != page.content

    off = server_factory(published_db, min_devices=MIN_DEVICES, read_memo_mb=0)
    with httpx.Client(base_url=off.url, timeout=10) as c:
        assert c.get("/v1/admin/stats", headers=auth).json()["read_memo"] is None
        assert c.get(f"/v1/segments/{seg_id}").content == expected.body


def test_a_late_read_refreshes_in_the_background_and_never_misses(published_db: str) -> None:
    """A 4 s life without spread: a read after 3.2 s (refresh due at 3 s) is served the kept
    answer and refreshes it in the background, so a read at 4.8 s (past the first life) is
    still a hit."""
    seg_id = _first_id(published_db)
    expected = _sync_feature(published_db, seg_id)

    async def run() -> None:
        reads = PublishedReads(Database(published_db))
        await reads.open(max_size=2, memo_bytes=1_000_000, memo_ttl_s=4.0)
        try:
            memo = reads.memo
            assert memo is not None and memo.listening
            memo.ttl_spread = 0.0
            assert await reads.feature(seg_id, min_devices=MIN_DEVICES) == expected
            page = await reads.page(
                BBOX, min_devices=MIN_DEVICES, after=None, limit=50, with_profile=True
            )
            kept, misses = memo.stats.kept, memo.stats.misses
            await asyncio.sleep(3.2)
            assert await reads.feature(seg_id, min_devices=MIN_DEVICES) == expected
            assert (
                await reads.page(
                    BBOX, min_devices=MIN_DEVICES, after=None, limit=50, with_profile=True
                )
                == page
            )

            async def refreshed() -> bool:
                return memo.stats.kept == kept + 2

            await _until(refreshed, "the two background refreshes are kept")
            await asyncio.sleep(4.8 - 3.2)
            assert await reads.feature(seg_id, min_devices=MIN_DEVICES) == expected
            assert (
                await reads.page(
                    BBOX, min_devices=MIN_DEVICES, after=None, limit=50, with_profile=True
                )
                == page
            )
            assert memo.stats.misses == misses  # every read since the first was a hit
        finally:
            await reads.close()
            reads.db.dispose()

    asyncio.run(run())


def test_past_its_life_a_kept_answer_is_served_while_refreshed_unless_the_refresh_fails(
    published_db: str,
) -> None:
    """A 1 s life and a 30 s stale window: a read at 1.3 s (nobody read it late in its life)
    is served the kept answer without waiting and refreshes it; when such a refresh fails the
    answer is forgotten, and the next read goes to the database."""
    seg_id = _first_id(published_db)
    expected = _sync_feature(published_db, seg_id)

    async def run() -> None:
        reads = PublishedReads(Database(published_db))
        await reads.open(max_size=2, memo_bytes=1_000_000, memo_ttl_s=1.0, memo_stale_s=30.0)
        try:
            memo = reads.memo
            assert memo is not None and memo.listening
            memo.ttl_spread = 0.0
            assert await reads.feature(seg_id, min_devices=MIN_DEVICES) == expected
            kept, misses = memo.stats.kept, memo.stats.misses
            await asyncio.sleep(1.3)
            assert await reads.feature(seg_id, min_devices=MIN_DEVICES) == expected
            assert (memo.stats.misses, memo.stats.stale_hits) == (misses, 1)

            async def refreshed() -> bool:
                return memo.stats.kept == kept + 1

            await _until(refreshed, "the stale answer's refresh is kept")
            assert await reads.feature(seg_id, min_devices=MIN_DEVICES) == expected
            assert memo.stats.stale_hits == 1  # the refreshed answer lives anew

            await asyncio.sleep(1.3)
            real_fetch = reads._fetch_one

            async def failing(*args: Any, **kwargs: Any) -> Any:
                raise DatabaseUnavailableError("the database went away during the refresh")

            reads._fetch_one = failing  # type: ignore[method-assign]
            assert await reads.feature(seg_id, min_devices=MIN_DEVICES) == expected  # stale
            await _until(lambda: _no_refreshes(reads), "the failed refresh is done")
            reads._fetch_one = real_fetch  # type: ignore[method-assign]
            assert await reads.feature(seg_id, min_devices=MIN_DEVICES) == expected
            assert memo.stats.misses == misses + 1  # forgotten: read from the database
        finally:
            await reads.close()
            reads.db.dispose()

    asyncio.run(run())


async def _no_refreshes(reads: PublishedReads) -> bool:
    return not reads._refreshes
