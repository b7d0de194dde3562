"""Privacy of the people who drive, through the real API on PostGIS (and SQLite).

- every public response (listing, segment, grade, exports, vector tiles) is scanned for trip
  ids, device ids, raw GNSS fixes and per-trip times: none occurs; a public route that this test
  does not know fails it until it is audited here;
- k-anonymity counts registered devices: one token posing as two phones publishes nothing at
  k = 2, two tokens publish nothing at the default k = 3 and publish at k = 2;
- the first and last `trim_m` of every trip never reach a pass (mapped back to the simulator's
  true odometer), for the default 200 m and for 400 m;
- the retention job (in-process loop and Celery beat) deletes raw bodies past the retention
  period and keeps what the aggregation needs;
- `DELETE /v1/trips/{id}` removes a device's trip, and the next aggregation run no longer
  counts it.
"""

from __future__ import annotations

import gzip
import itertools
import math
import re
import time
from collections.abc import Callable
from datetime import datetime, timedelta
from typing import Any

import mapbox_vector_tile
import numpy as np
import orjson
import pytest
import sqlalchemy as sa
from fastapi.routing import APIRoute

from app.aggregation.segment import aggregate_segment
from app.api.main import create_app
from app.processing import aggregation, retention
from app.processing import trips as processing_trips
from app.processing.context import ProcessingContext
from app.settings import Settings
from app.simulation import generate
from app.store import Database, TripStatus, utcnow
from app.store import segments as store_segments
from app.store import trips as store_trips
from app.store.models import PassRow, TripFingerprintRow, TripResultRow, TripRow
from app.store.retention import RAW_DELETED_REASON
from app.version import ALGORITHM_VERSION

from .conftest import OPERATOR_TOKEN, LiveServer, World
from .helpers import (
    GZIP,
    CeleryWorker,
    app_routes,
    process_fleet,
    published,
    sql,
    upload_fleet,
    world_bbox,
)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


def process_all(ctx: ProcessingContext, trip_ids: list[str]) -> None:
    for trip_id in trip_ids:
        assert processing_trips.process_stored_trip(ctx, trip_id) == "processed", trip_id


# --- 1. public responses ---------------------------------------------------------------------

# Every public GET route and how this audit calls it ({seg}: a published segment id, {bbox}: the
# world's bbox, {lat}/{lon}: a point on a published segment, {z}/{x}/{y}: the tile over it).
# Static files of the map page carry no data.
AUDITED_PUBLIC_ROUTES: dict[str, list[str]] = {
    "/v1/segments": [
        "/v1/segments?bbox={bbox}&profile=true&limit=1000",
        "/v1/segments?bbox={bbox}",
    ],
    "/v1/segments/{segment_id}": ["/v1/segments/{seg}"],
    "/v1/grade": [
        "/v1/grade?lat={lat}&lon={lon}",
        "/v1/grade?lat={lat}&lon={lon}&bearing={bearing}",
    ],
    "/v1/segments.geojson": ["/v1/segments.geojson", "/v1/segments.geojson?bbox={bbox}"],
    "/v1/segments.csv": ["/v1/segments.csv"],
    "/v1/segments/{segment_id}/osm": ["/v1/segments/{seg}/osm"],
    "/v1/tiles/{z}/{x}/{y}.mvt": ["/v1/tiles/{z}/{x}/{y}.mvt"],
    "/healthz": ["/healthz"],
    "/v1/tiles.json": ["/v1/tiles.json"],
    "/v1/style.json": ["/v1/style.json"],
    "/ogc": ["/ogc"],
    "/ogc/": ["/ogc/"],
    "/ogc/conformance": ["/ogc/conformance"],
    "/ogc/collections": ["/ogc/collections"],
    "/ogc/collections/{collection_id}": ["/ogc/collections/segments"],
    "/ogc/collections/{collection_id}/schema": ["/ogc/collections/segments/schema"],
    "/ogc/collections/{collection_id}/items": [
        "/ogc/collections/segments/items?profile=true",
        "/ogc/collections/segments/items?bbox={bbox}&limit=3",
    ],
    "/ogc/collections/{collection_id}/items/{feature_id}": [
        "/ogc/collections/segments/items/{seg}"
    ],
}
STATIC_ROUTES = {
    "/",
    "/static/{name}",
    "/v1/sprites/{name}",
    "/docs",
    "/docs/oauth2-redirect",
    "/redoc",
    "/openapi.json",
}
AUTHENTICATED_PREFIXES = ("/v1/admin/", "/v1/trips", "/v1/ingest/")


def public_get_routes() -> set[str]:
    app = create_app(Settings.build(operator_tokens=[OPERATOR_TOKEN], worker="none"))
    paths = set()
    for r in app_routes(app.routes):
        if isinstance(r, APIRoute) and "GET" not in r.methods:
            continue
        paths.add(getattr(r, "path", ""))
    return {p for p in paths if p and not p.startswith(AUTHENTICATED_PREFIXES)}


def test_every_public_route_is_audited() -> None:
    unknown = public_get_routes() - set(AUDITED_PUBLIC_ROUTES) - STATIC_ROUTES
    assert not unknown, f"public routes without a privacy audit in this file: {sorted(unknown)}"


NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")
ISO_TIME = re.compile(rb"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d(?:\.\d+)?(?:Z|[+-]\d\d:\d\d)?")


class Secrets:
    """What must never appear in a public response, gathered from the database and the trips."""

    def __init__(self, db_url: str, world: World) -> None:
        self.strings: set[str] = set()
        self.fixes: set[tuple[float, float]] = set()
        self.times: set[datetime] = set()
        t_lo, t_hi = math.inf, -math.inf
        for trip_id, device_id, reported, vehicle, *times in sql(
            db_url,
            "SELECT trip_id, device_id, reported_device_id, vehicle_id, created_at, updated_at, "
            "processed_at FROM trips",
        ):
            self.strings |= {s for s in (trip_id, device_id, reported, vehicle) if s}
            self.times |= {_utc(t) for t in times if t is not None}
        for t0, t1 in sql(db_url, "SELECT t_start_s, t_end_s FROM passes"):
            t_lo, t_hi = min(t_lo, t0), max(t_hi, t1)
        for path in world.trip_paths:
            doc = orjson.loads(gzip.decompress(path.read_bytes()))
            gps = doc["streams"]["gps"]
            self.fixes |= {
                (round(lo, 7), round(la, 7)) for lo, la in zip(gps["lon"], gps["lat"], strict=True)
            }
            t_lo = min(t_lo, gps["t"][0], doc["streams"]["accelerometer"]["t"][0])
            t_hi = max(t_hi, gps["t"][-1], doc["streams"]["accelerometer"]["t"][-1])
        # any number within a day of a trip's clock is a per-trip time
        self.epoch_range = (t_lo - 86_400.0, t_hi + 86_400.0)
        assert self.strings and self.fixes and self.times and math.isfinite(t_lo)

    def leaks(self, body: bytes) -> list[str]:
        found = [f"id {s!r}" for s in self.strings if s.encode() in body]
        numbers = [float(m) for m in NUMBER.findall(body)]
        lo, hi = self.epoch_range
        found += [f"trip-clock time {x}" for x in numbers if lo <= x <= hi]
        found += [
            f"raw fix {a},{b}"
            for a, b in itertools.pairwise(numbers)
            if (round(a, 7), round(b, 7)) in self.fixes
        ]
        for m in ISO_TIME.findall(body):
            try:
                t = datetime.fromisoformat(m.decode().replace("Z", "+00:00"))
            except ValueError:
                continue
            if _utc(t) in self.times:
                found.append(f"per-trip time {m.decode()}")
        return found


def _utc(t: datetime) -> datetime:
    from datetime import UTC

    return t.replace(tzinfo=UTC) if t.tzinfo is None else t.astimezone(UTC)


def _tile_of(lon: float, lat: float, z: int) -> tuple[int, int]:
    n = 1 << z
    x = int((lon + 180.0) / 360.0 * n)
    y = int((1.0 - math.asinh(math.tan(math.radians(lat))) / math.pi) / 2.0 * n)
    return x, y


@pytest.mark.postgis
def test_public_responses_hold_no_trip_device_raw_point_or_trip_time(
    server_factory: Callable[..., LiveServer], pg_clean_url: str, small_world: World
) -> None:
    srv = server_factory(pg_clean_url, min_devices=1, dem=small_world.dem_path)
    _, trip_ids = process_fleet(srv, small_world)
    # the stored estimates do carry trip ids (CRH source weights): they must stay inside
    weights = sql(pg_clean_url, "SELECT source_weights FROM segment_estimates")
    assert any(set(w[0]) & set(trip_ids) for w in weights)

    secrets = Secrets(pg_clean_url, small_world)
    features = published(srv, small_world)
    assert features
    seg_id, feat = next(iter(features.items()))
    coords = np.array(feat["geometry"]["coordinates"])
    k = len(coords) // 2
    lon, lat = (coords[k - 1] + coords[k]) / 2 if k else coords[0]
    (lo0, la0), (lo1, la1) = coords[max(k - 1, 0)], coords[max(k, 1)]
    bearing = math.degrees(math.atan2((lo1 - lo0) * math.cos(math.radians(la0)), la1 - la0)) % 360
    z = 16
    x, y = _tile_of(lon, lat, z)
    values = {"seg": seg_id, "bbox": world_bbox(small_world), "lat": lat, "lon": lon}
    values["bearing"] = bearing
    values |= {"z": z, "x": x, "y": y}
    audited = 0
    with srv.client() as anon:
        for route in sorted(public_get_routes() - STATIC_ROUTES):
            for template in AUDITED_PUBLIC_ROUTES[route]:
                r = anon.get(template.format(**values))
                assert r.status_code == 200, (template, r.text[:300])
                body = r.content
                if route.endswith(".mvt"):
                    tile = mapbox_vector_tile.decode(body)
                    assert any(layer["features"] for layer in tile.values()), "empty tile"
                    body = orjson.dumps(tile)
                head = "\n".join(f"{k}: {v}" for k, v in r.headers.items()).encode()
                leaked = secrets.leaks(body + b"\n" + head)
                assert not leaked, (template, leaked[:5])
                audited += 1
    # every public data route of the app was called, each at least once
    assert audited >= len(public_get_routes() - STATIC_ROUTES) >= 3
    # the scan does find them where they belong (a control): an operator's view of a trip
    with srv.operator as op:
        assert secrets.leaks(op.get(f"/v1/trips/{trip_ids[0]}").content)


# --- 2. k-anonymity --------------------------------------------------------------------------


def visible(srv: LiveServer, world: World) -> tuple[dict[str, Any], int, dict[str, int]]:
    """What the public sees of the segments: the listed features, the number of estimates, and
    how many segments each read path shows (the exports where the app has them)."""
    feats = published(srv, world)
    routes = public_get_routes()
    with srv.operator as op:
        stats = op.get("/v1/admin/stats").json()
    counts = {"stats": stats["published_segments"], "listing": len(feats)}
    with srv.client() as anon:
        if "/v1/segments.csv" in routes:
            rows = anon.get("/v1/segments.csv").text.strip().splitlines()[1:]
            counts["csv"] = len({r.split(",")[0] for r in rows})
        if "/v1/segments.geojson" in routes:
            counts["geojson"] = len(anon.get("/v1/segments.geojson").json()["features"])
        counts["ogc"] = anon.get("/ogc/collections/segments/items?limit=1").json()["numberMatched"]
        counts["direct"] = [
            anon.get(f"/v1/segments/{sid}").status_code for sid in stats_segments(srv)
        ].count(200)
    return feats, stats["estimates"], counts


def stats_segments(srv: LiveServer) -> list[str]:
    rows = sql(srv.settings.store.resolved_database_url, "SELECT segment_id FROM segment_estimates")
    return [r[0] for r in rows]


def test_k_anonymity_counts_registered_devices_not_claimed_phones(
    server_factory: Callable[..., LiveServer], sqlite_url: str, small_world: World
) -> None:
    """One token uploading the trips of two phones is one device: nothing is published at
    k = 2, although the documents name two phones (two truth-discovery sources)."""
    srv = server_factory(sqlite_url, min_devices=2, dem=small_world.dem_path)
    with srv.operator as op:
        op.post(
            "/v1/admin/roads",
            content=small_world.roads_bytes,
            headers={"Content-Type": "application/geo+json"},
        )
    token = srv.new_device("one phone, two names")[1]
    ids = []
    with srv.client(token) as dev:
        for path in small_world.trip_paths:
            r = dev.post("/v1/trips", content=path.read_bytes(), headers=GZIP)
            assert r.status_code == 202
            ids.append(r.json()["trip_id"])
    ctx = ProcessingContext.from_settings(srv.settings)
    try:
        process_all(ctx, ids)
        aggregation.aggregate_dirty(ctx)
    finally:
        ctx.close()
    _, n_estimates, counts = visible(srv, small_world)
    assert n_estimates > 0
    assert set(counts.values()) == {0}, counts
    rows = sql(sqlite_url, "SELECT max(n_sources), max(n_devices) FROM segment_estimates")
    assert tuple(rows[0]) == (2, 1)


@pytest.mark.postgis
def test_a_segment_is_published_only_once_k_devices_contributed(
    server_factory: Callable[..., LiveServer], pg_clean_url: str, small_world: World
) -> None:
    srv = server_factory(pg_clean_url, dem=small_world.dem_path)  # default k = 3
    assert srv.settings.privacy.min_devices == 3
    process_fleet(srv, small_world)  # two phones
    _, n_estimates, counts = visible(srv, small_world)
    assert n_estimates > 0 and set(counts.values()) == {0}, counts
    with srv.client() as anon:
        feature = sql(pg_clean_url, "SELECT ST_AsText(ST_PointOnSurface(geom)) FROM segments")
        lon, lat = map(float, feature[0][0][6:-1].split())
        assert anon.get("/v1/grade", params={"lat": lat, "lon": lon}).status_code == 404
    # the threshold is applied when reading: the same data served with k = 2
    two = server_factory(pg_clean_url, min_devices=2)
    features, _, counts = visible(two, small_world)
    n_two = sql(pg_clean_url, "SELECT count(*) FROM segment_estimates WHERE n_devices >= 2")[0][0]
    assert n_two > 0 and set(counts.values()) == {n_two}, counts
    assert all(f["properties"]["n_devices"] >= 2 for f in features.values())


# --- 3. trimming -----------------------------------------------------------------------------


def contributing_distances(db: Database, trip_id: str, series: dict[str, np.ndarray]) -> np.ndarray:
    """True odometer (m) of every profile bin of the trip's passes that holds a value."""
    out = []
    with db.unit_of_work(write=False) as s:
        rows = s.scalars(sa.select(PassRow).where(PassRow.trip_id == trip_id)).all()
        for row in rows:
            p = store_trips.row_to_pass(row)
            has = np.isfinite(p.gyro_deg) | np.isfinite(p.indiv_deg)
            t = p.t_start_s + p.time_s[has].astype(np.float64)
            out.append(np.interp(t, series["t_s"], series["s_m"]))
    return np.concatenate(out) if out else np.zeros(0)


@pytest.mark.parametrize("trim_m", [200.0, 400.0])
def test_the_first_and_last_stretch_of_a_trip_never_contributes(
    server_factory: Callable[..., LiveServer],
    sqlite_url: str,
    small_world: World,
    trim_m: float,
) -> None:
    sim = generate("small", 7)  # the same fleet as small_world, with its true odometers
    trip = sim.trips[0]
    total_m = float(trip.series["s_m"][-1])
    settings = {"dem": small_world.dem_path, "min_devices": 1}
    if trim_m != 200.0:
        settings["trim_m"] = trim_m
    srv = server_factory(sqlite_url, **settings)
    assert srv.settings.privacy.trim_m == trim_m  # 200 m is the default
    upload_fleet(srv, small_world)
    ctx = ProcessingContext.from_settings(srv.settings)
    try:
        assert processing_trips.process_stored_trip(ctx, trip.trip_id) == "processed"
        s = contributing_distances(ctx.db, trip.trip_id, trip.series)
        # the same trip with trimming off reaches both ends of the drive
        untrimmed = ProcessingContext(ctx.db, _with_trim(ctx, 0.0))
        assert (
            processing_trips.process_stored_trip(untrimmed, trip.trip_id, force=True) == "processed"
        )
        s0 = contributing_distances(ctx.db, trip.trip_id, trip.series)
    finally:
        ctx.close()
    # tolerance: the service's odometer integrates the measured speed, not the true one
    tol_m = 0.02 * trim_m + 5.0
    assert s.size > 100
    assert s.min() >= trim_m - tol_m, s.min()
    assert s.max() <= total_m - trim_m + tol_m, (s.max(), total_m)
    assert s0.min() < trim_m - 2 * tol_m or s0.max() > total_m - trim_m + 2 * tol_m


def _with_trim(ctx: ProcessingContext, trim_m: float) -> Any:
    from dataclasses import replace

    return replace(ctx.config, params=replace(ctx.config.params, trim_m=trim_m))


# --- 4. retention ----------------------------------------------------------------------------


def age_trip(url: str, trip_id: str, days: float) -> None:
    sql(
        url,
        "UPDATE trips SET created_at = :t WHERE trip_id = :id",
        t=utcnow() - timedelta(days=days),
        id=trip_id,
    )


@pytest.mark.parametrize("db_kind", ["sqlite", pytest.param("postgis", marks=pytest.mark.postgis)])
def test_retention_deletes_old_raw_trips_and_keeps_what_aggregation_needs(
    server_factory: Callable[..., LiveServer],
    small_world: World,
    request: pytest.FixtureRequest,
    db_kind: str,
) -> None:
    url = request.getfixturevalue("sqlite_url" if db_kind == "sqlite" else "pg_clean_url")
    srv = server_factory(url, min_devices=1, dem=small_world.dem_path, retention_days=30)
    tokens, ids = upload_fleet(srv, small_world)
    ctx = ProcessingContext.from_settings(srv.settings)
    try:
        old, recent, never = ids[0], ids[1], ids[2]
        process_all(ctx, [old, recent])
        aggregation.aggregate_dirty(ctx)
        before = published(srv, small_world)
        age_trip(url, old, 31)
        age_trip(url, never, 45)  # uploaded, never processed (a broken worker, say)
        age_trip(url, ids[3], 29)
        stats = retention.purge_raw_trips(ctx)
        assert stats.trips_cleared == 2
        with ctx.db.unit_of_work(write=False) as s:
            rows = {
                r.trip_id: r
                for r in s.scalars(
                    sa.select(TripRow).options(sa.orm.undefer(TripRow.raw_gzip))
                ).all()
            }
            n_passes = store_trips.count_passes(s, old)
            times = s.execute(
                sa.select(PassRow.t_start_s, PassRow.t_end_s).where(PassRow.trip_id == old)
            ).all()
        assert rows[old].raw_gzip == b"" and rows[old].raw_deleted_at is not None
        assert rows[old].status == TripStatus.PROCESSED and rows[old].raw_sha256
        assert rows[never].raw_gzip == b"" and rows[never].status == TripStatus.REJECTED
        assert rows[never].reason == RAW_DELETED_REASON
        for keep in (recent, ids[3]):
            assert len(rows[keep].raw_gzip) > 1000 and rows[keep].raw_deleted_at is None
        # kept: the passes (without their trip-clock times), so the aggregate does not change
        assert n_passes > 0 and all(t == (0.0, 0.0) for t in times)
        assert aggregation.aggregate_dirty(ctx).updated == 0
        assert published(srv, small_world) == before
        # a second run has nothing left to do; a reprocess cannot resurrect the trip
        assert retention.purge_raw_trips(ctx).trips_cleared == 0
        assert processing_trips.process_stored_trip(ctx, old, force=True) == "raw_deleted"
        with srv.operator as op:
            assert op.post(f"/v1/admin/trips/{old}/reprocess").status_code == 202
        assert processing_trips.process_stored_trip(ctx, old) == "raw_deleted"
        with ctx.db.unit_of_work(write=False) as s:
            row = store_trips.get(s, old)
            assert row is not None and row.status == TripStatus.PROCESSED
            assert store_trips.count_passes(s, old) == n_passes
    finally:
        ctx.close()
    # the sha256 is kept: the device uploading the same recording again is told it is stored
    with srv.client(tokens[small_world.device_of[old]]) as dev:
        r = dev.post("/v1/trips", content=small_world.trip_paths[0].read_bytes(), headers=GZIP)
        assert r.status_code == 202 and r.json()["duplicate"] is True


def test_the_in_process_loop_runs_the_retention_job(
    server_factory: Callable[..., LiveServer], sqlite_url: str, small_world: World
) -> None:
    srv = server_factory(
        sqlite_url,
        worker="inprocess",
        retention_days=1,
        retention_interval_s=0.2,
        aggregation_interval_s=3600,
        sweep_interval_s=3600,
        sweep_age_s=3600,
    )
    token = srv.new_device("p")[1]
    with srv.client(token) as dev:
        r = dev.post("/v1/trips", content=small_world.trip_paths[0].read_bytes(), headers=GZIP)
        assert r.status_code == 202
    trip_id = r.json()["trip_id"]
    # the upload itself was queued for the in-process worker; make it old before it is done
    age_trip(sqlite_url, trip_id, 2)
    deadline = time.monotonic() + 30
    while not sql(sqlite_url, "SELECT raw_deleted_at FROM trips WHERE trip_id = :t", t=trip_id)[0][
        0
    ]:
        assert time.monotonic() < deadline, "the retention loop did not run"
        time.sleep(0.1)


# --- 5. a device deletes its trip ------------------------------------------------------------


@pytest.mark.postgis
def test_a_device_deletes_its_trip_and_the_next_aggregation_forgets_it(
    server_factory: Callable[..., LiveServer], pg_clean_url: str, small_world: World
) -> None:
    srv = server_factory(pg_clean_url, min_devices=1, dem=small_world.dem_path)
    tokens, ids = process_fleet(srv, small_world)
    ctx = ProcessingContext.from_settings(srv.settings)
    try:
        before = published(srv, small_world)
        victim = ids[0]
        with ctx.db.unit_of_work(write=False) as s:
            touched = set(s.scalars(sa.select(PassRow.segment_id).where(PassRow.trip_id == victim)))
        assert touched
        owner = tokens[small_world.device_of[victim]]
        other = next(t for p, t in tokens.items() if t != owner)
        with srv.client(other) as dev:
            assert dev.delete(f"/v1/trips/{victim}").status_code == 404
        with srv.client() as anon:
            assert anon.delete(f"/v1/trips/{victim}").status_code == 401
        with srv.operator as op:
            assert op.delete(f"/v1/trips/{victim}").status_code == 403
        with srv.client(owner) as dev:
            assert dev.delete(f"/v1/trips/{victim}").status_code == 204
            assert dev.get(f"/v1/trips/{victim}").status_code == 404
            assert dev.delete(f"/v1/trips/{victim}").status_code == 404
        for model in (TripRow, TripResultRow, PassRow, TripFingerprintRow):
            with ctx.db.unit_of_work(write=False) as s:
                n = s.scalar(
                    sa.select(sa.func.count()).select_from(model).where(model.trip_id == victim)
                )
                assert n == 0, model.__tablename__
        with ctx.db.unit_of_work(write=False) as s:
            assert touched <= set(store_segments.dirty_ids(s))
        # until the next run the published estimates are the old ones; then they change
        assert published(srv, small_world) == before
        stats = aggregation.aggregate_dirty(ctx)
        assert stats.done == len(touched)
        after = published(srv, small_world)
        for sid in touched:
            old = before[sid]["properties"]
            if sid not in after:
                assert old["n_trips"] == 1  # only the deleted trip drove it
                continue
            new = after[sid]["properties"]
            assert new["n_trips"] == old["n_trips"] - 1
            assert new["profile"]["grade_deg"] != old["profile"]["grade_deg"]
            # ... and equal the aggregate of the remaining trips' passes
            with ctx.db.unit_of_work(write=False) as s:
                inp = store_segments.aggregation_input(s, sid, ALGORITHM_VERSION)
                seg = store_segments.get(s, sid)
                assert seg is not None
            assert victim not in {p.trip_id for p in inp.passes}
            expected = aggregate_segment(sid, seg.length_m, inp.passes, None, ctx.params)
            assert expected is not None and not isinstance(expected, tuple)
            got = np.array([np.nan if v is None else v for v in new["profile"]["grade_deg"]])
            np.testing.assert_allclose(got, np.round(expected.grade_deg, 3), atol=2e-3)
        for sid in set(before) - touched:
            assert after[sid]["properties"]["n_trips"] == before[sid]["properties"]["n_trips"]
    finally:
        ctx.close()


def test_deleting_a_trip_being_processed_drops_the_workers_results(
    server_factory: Callable[..., LiveServer], sqlite_url: str, small_world: World
) -> None:
    """A worker holding the lease when the device deletes the trip cannot write it back."""
    srv = server_factory(sqlite_url, min_devices=1, dem=small_world.dem_path)
    tokens, ids = upload_fleet(srv, small_world)
    db = Database(sqlite_url)
    try:
        now = utcnow()
        with db.unit_of_work() as s:
            assert store_trips.claim(s, ids[0], "w" * 32, now, now + timedelta(minutes=5))
        with srv.client(tokens[small_world.device_of[ids[0]]]) as dev:
            assert dev.delete(f"/v1/trips/{ids[0]}").status_code == 204
        with db.unit_of_work() as s:
            assert not store_trips.finish(
                s,
                ids[0],
                "w" * 32,
                status=TripStatus.PROCESSED,
                reason=None,
                summary={},
                algorithm_version=ALGORITHM_VERSION,
                now=utcnow(),
            )
            assert store_trips.get(s, ids[0]) is None
    finally:
        db.dispose()


# --- 6. the Celery beat schedule -------------------------------------------------------------


@pytest.mark.redis
@pytest.mark.celery
@pytest.mark.postgis
def test_celery_beat_runs_the_retention_job(
    server_factory: Callable[..., LiveServer],
    pg_clean_url: str,
    redis_clean_url: str,
    small_world: World,
    start_celery_worker: Callable[..., CeleryWorker],
) -> None:
    srv = server_factory(pg_clean_url, min_devices=1, dem=small_world.dem_path)
    _, ids = process_fleet(srv, small_world, n_processed=1, aggregate=False)
    age_trip(pg_clean_url, ids[0], 3)
    worker = start_celery_worker(
        pg_clean_url,
        redis_clean_url,
        small_world,
        "retention",
        ROADGRADE_RETENTION_DAYS="2",
        ROADGRADE_RETENTION_INTERVAL_S="1",
        ROADGRADE_SWEEP_AGE_S="3600",
    )
    deadline = time.monotonic() + 60
    while True:
        rows = sql(
            pg_clean_url,
            "SELECT trip_id, raw_deleted_at, status FROM trips ORDER BY trip_id",
        )
        done = {r[0]: (r[1] is not None, r[2]) for r in rows}
        if done[ids[0]][0]:
            break
        assert time.monotonic() < deadline, worker.log()[-3000:]
        time.sleep(0.3)
    assert done[ids[0]] == (True, TripStatus.PROCESSED)
    # the others were uploaded just now: kept (and still queued: the sweeper waits an hour)
    assert all(done[t] == (False, TripStatus.QUEUED) for t in ids[1:])
    assert "roadgrade.purge_raw_trips" in worker.log()
