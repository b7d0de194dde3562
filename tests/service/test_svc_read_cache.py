"""The fast read path of /v1/segments: the same bytes as the generic serialiser, the cached
features kept in step with the estimates and the roads, ETag / If-None-Match and
Cache-Control. On SQLite and on PostGIS.

The reference bodies are built here from ORM rows with `app.processing.exports.
segment_feature` rendered by `GeoJSONResponse`, which is what the routes sent before the
read path served stored bytes.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import httpx
import numpy as np
import orjson
import pytest
import sqlalchemy as sa

from app.api.responses import GeoJSONResponse
from app.processing.exports import segment_feature
from app.store import Database, migrate
from app.store import segments as store_segments
from app.store.bbox import BBox

from .conftest import LiveServer
from .helpers import grid_roads, metre_estimate, save_estimates, sql

MIN_DEVICES = 3
BBOX = BBox(7.3995, 43.6995, 7.4035, 43.7035)
BBOX_COORDS = "7.3995,43.6995,7.4035,43.7035"
BBOX_QUERY = f"{BBOX_COORDS}&limit=5"  # the servers' largest page


def noisy_estimate(segment_id: str, length_m: float, seed: int, n_devices: int = 3) -> Any:
    """A profile with unknown bins, negative zeros and many decimals (float32 noise)."""
    rng = np.random.default_rng(seed)
    n = int(np.ceil(length_m))
    grade = rng.normal(0.0, 3.0, n)
    grade[rng.random(n) < 0.2] = np.nan
    grade[1] = -0.0001
    est = metre_estimate(
        segment_id,
        length_m,
        grade,
        grade[::2],
        spread_deg=0.1234567,
        n_obs=2.55,
        counts=(5, 2, n_devices),
        source_weights={"crh": 1.0},
    )
    est.spread_deg[rng.random(n) < 0.1] = np.nan
    return est


def save_all(url: str, seed: int) -> list[str]:
    """Store an estimate for every segment (the first one below the device threshold)."""

    def estimate(k: int, seg_id: str, length_m: float) -> tuple[Any, int]:
        est = noisy_estimate(seg_id, length_m, seed + k, 2 if k == 0 else MIN_DEVICES)
        return est, est.n_devices

    return save_estimates(url, estimate, digest=f"d{seed}")


def reference_feature(url: str, segment_id: str) -> bytes | None:
    db = Database(url)
    with db.unit_of_work(write=False) as s:
        item = store_segments.get_published(s, segment_id, MIN_DEVICES)
        body = None if item is None else GeoJSONResponse(segment_feature(item, with_profile=True))
    db.dispose()
    return None if body is None else bytes(body.body)


def reference_page(url: str, response: httpx.Response, *, after: str | None, limit: int) -> bytes:
    """The page the generic serialiser renders for the request that gave `response`."""
    profile = response.request.url.params.get("profile") == "true"
    db = Database(url)
    with db.unit_of_work(write=False) as s:
        rows, next_id = store_segments.published_in_bbox(
            s, BBOX, min_devices=MIN_DEVICES, after=after, limit=limit
        )
        features = [segment_feature(r, with_profile=profile) for r in rows]
    db.dispose()
    links = orjson.loads(response.content)["links"]
    assert links[0] == {"rel": "self", "href": str(response.request.url)}
    assert (len(links) == 2) == (next_id is not None)
    content = {
        "type": "FeatureCollection",
        "features": features,
        "numberReturned": len(features),
        "next_cursor": orjson.loads(response.content)["next_cursor"],
        "links": links,
    }
    return bytes(GeoJSONResponse(content).body)


@pytest.fixture
def served(server_factory: Callable[..., LiveServer], db_url: str) -> tuple[LiveServer, str]:
    srv = server_factory(db_url, min_devices=MIN_DEVICES, max_bbox_deg2=0.01, max_page_size=5)
    srv.import_roads(grid_roads(4))
    return srv, db_url


def assert_pages_match(srv: LiveServer, url: str, profile: bool) -> int:
    """Walk every page of the bbox; each must be the generic serialiser's bytes."""
    n_pages = 0
    after: str | None = None
    link = f"/v1/segments?bbox={BBOX_COORDS}&limit=3&profile={str(profile).lower()}"
    with srv.client() as c:
        while link:
            r = c.get(link)
            assert r.status_code == 200, r.text
            assert r.headers["content-type"] == "application/geo+json"
            assert r.content == reference_page(url, r, after=after, limit=3)
            page = orjson.loads(r.content)
            n_pages += 1
            if page["features"]:
                after = page["features"][-1]["id"]
            nxt = [x["href"] for x in page["links"] if x["rel"] == "next"]
            link = nxt[0] if nxt else ""
    return n_pages


def test_reads_are_the_generic_serialisers_bytes(served: tuple[LiveServer, str]) -> None:
    srv, url = served
    ids = save_all(url, seed=1)
    assert sql(url, "SELECT count(*) FROM segment_features")[0][0] == len(ids)
    with srv.client() as c:
        for seg_id in ids:
            r = c.get(f"/v1/segments/{seg_id}")
            expected = reference_feature(url, seg_id)
            if expected is None:
                assert r.status_code == 404
                continue
            assert r.status_code == 200 and r.content == expected
            assert b"null" in r.content and b"-0.0" in r.content
    assert assert_pages_match(srv, url, profile=True) > 1
    assert assert_pages_match(srv, url, profile=False) > 1
    # without the cache (stale or missing rows) the read serialises the columns: same bytes
    sql(url, "UPDATE segment_features SET input_digest = 'stale'")
    with srv.client() as c:
        assert c.get(f"/v1/segments/{ids[1]}").content == reference_feature(url, ids[1])
    assert_pages_match(srv, url, profile=True)
    sql(url, "DELETE FROM segment_features")
    assert_pages_match(srv, url, profile=False)


def test_etag_and_if_none_match(served: tuple[LiveServer, str]) -> None:
    srv, url = served
    ids = save_all(url, seed=2)
    with srv.client() as c:
        for path in (f"/v1/segments/{ids[1]}", f"/v1/segments?bbox={BBOX_QUERY}&profile=true"):
            first = c.get(path)
            etag = first.headers["etag"]
            assert etag.startswith('"') and etag.endswith('"') and len(etag) == 34
            assert first.headers["cache-control"] == "public, max-age=60"
            assert c.get(path).headers["etag"] == etag  # stable
            for header in (etag, f"W/{etag}", f'"other", {etag}', "*"):
                again = c.get(path, headers={"If-None-Match": header})
                assert again.status_code == 304 and again.content == b"", header
                assert again.headers["etag"] == etag
            changed = c.get(path, headers={"If-None-Match": '"something-else"'})
            assert changed.status_code == 200 and changed.content == first.content
        # the page without profiles is another entity
        plain = c.get(f"/v1/segments?bbox={BBOX_QUERY}").headers["etag"]
        with_profile = c.get(f"/v1/segments?bbox={BBOX_QUERY}&profile=true").headers["etag"]
        assert plain != with_profile


def test_a_new_estimate_or_road_geometry_replaces_the_cached_feature(
    served: tuple[LiveServer, str],
) -> None:
    srv, url = served
    ids = save_all(url, seed=3)
    path = f"/v1/segments/{ids[1]}"
    page = f"/v1/segments?bbox={BBOX_QUERY}&profile=true"
    with srv.client() as c:
        before, page_before = c.get(path), c.get(page)
        # a re-aggregation writes a new estimate: new bytes, new ETag, the old one no longer 304s
        save_all(url, seed=4)
        after = c.get(path, headers={"If-None-Match": before.headers["etag"]})
        assert after.status_code == 200 and after.content != before.content
        assert after.content == reference_feature(url, ids[1])
        assert after.headers["etag"] != before.headers["etag"]
        page_after = c.get(page, headers={"If-None-Match": page_before.headers["etag"]})
        assert page_after.status_code == 200 and page_after.content != page_before.content
        # an aggregation that finds no pass left deletes the estimate and its feature
        db = Database(url)
        with db.unit_of_work() as s:
            store_segments.delete_estimate(s, ids[1])
        db.dispose()
        assert c.get(path).status_code == 404
        left = sql(url, "SELECT count(*) FROM segment_features WHERE segment_id = :i", i=ids[1])
        assert left[0][0] == 0
    # the road network re-imported with a moved street: the feature shows the new geometry
    moved = grid_roads(4)
    for feat in moved["features"]:
        feat["geometry"]["coordinates"][1][0] += 0.00005
    srv.import_roads(moved)
    with srv.client() as c:
        for seg_id in ids[2:]:
            assert c.get(f"/v1/segments/{seg_id}").content == reference_feature(url, seg_id)
    assert_pages_match(srv, url, profile=False)


def test_the_migration_backfills_the_cache(served: tuple[LiveServer, str]) -> None:
    _, url = served
    ids = save_all(url, seed=5)
    published = {i: reference_feature(url, i) for i in ids}
    migrate.downgrade(url, "0004_segment_summary")
    engine = sa.create_engine(url)
    assert not sa.inspect(engine).has_table("segment_features")
    engine.dispose()
    migrate.upgrade(url)
    assert sql(url, "SELECT count(*) FROM segment_features")[0][0] == len(ids)
    stored = dict(sql(url, "SELECT segment_id, profile_feature_json FROM segment_features"))
    for seg_id, body in published.items():
        if body is not None:
            assert bytes(stored[seg_id]) == body
