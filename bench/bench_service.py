"""Service benchmarks, on the embedded default (SQLite) and on PostGIS.

    ./.venv/bin/python bench/bench_service.py [--skip-postgis] [--out out/bench-service.json]

1. Upload throughput: simulated trips (gzip) posted over HTTP by 4 client threads to an API that
   only stores them (worker=none), in trips/s and MB/s of request body.
2. Read latency on 10,000 published segments: p50/p99 of GET /v1/segments/{id} (full profile)
   and of GET /v1/segments?bbox=... (a ~100-segment window, without profiles).
3. Aggregation: 1,000 segments with 20 passes each through app.processing (the core's CRH),
   wall time.

The segment network is a street grid split at its intersections; the estimates and passes of
parts 2 and 3 are synthetic (a known grade plus noise and drift), written with the store's own
functions, because real fleets of that size would take hours to simulate.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import sqlalchemy as sa

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.estimation.products import PassProduct, SegmentEstimate  # noqa: E402
from app.processing import aggregation  # noqa: E402
from app.processing.context import ProcessingContext  # noqa: E402
from app.roads import build_network, roads_from_geojson  # noqa: E402
from app.settings import Settings  # noqa: E402
from app.store import Database, TripStatus, migrate, utcnow  # noqa: E402
from app.store import devices as store_devices  # noqa: E402
from app.store import segments as store_segments  # noqa: E402
from app.store import trips as store_trips  # noqa: E402
from app.store.models import TripRow  # noqa: E402

OPERATOR = "bench-operator-token-0123456789"
PG_DEFAULT = "postgresql+psycopg://postgres@127.0.0.1:5432/test"


def grid_geojson(n: int, spacing_deg: float = 0.0005) -> dict[str, Any]:
    feats = []
    for i in range(n):
        row = [[7.0 + j * spacing_deg, 43.0 + i * spacing_deg] for j in range(n)]
        col = [[7.0 + i * spacing_deg, 43.0 + j * spacing_deg] for j in range(n)]
        for name, coords in ((f"row{i}", row), (f"col{i}", col)):
            feats.append(
                {
                    "type": "Feature",
                    "properties": {"id": name},
                    "geometry": {"type": "LineString", "coordinates": coords},
                }
            )
    return {"type": "FeatureCollection", "features": feats}


def start_api(settings: Settings) -> tuple[Any, threading.Thread, str]:
    import socket

    import uvicorn

    from app.api.main import create_app

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(
        uvicorn.Config(create_app(settings), host="127.0.0.1", port=port, log_level="warning")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.05)
    return server, thread, f"http://127.0.0.1:{port}"


def percentiles(samples: list[float]) -> dict[str, float]:
    a = np.asarray(samples) * 1000.0
    return {
        "p50_ms": round(float(np.percentile(a, 50)), 2),
        "p99_ms": round(float(np.percentile(a, 99)), 2),
        "n": len(samples),
    }


# --- 1. uploads -----------------------------------------------------------------------------


def bench_uploads(db_url: str, data_dir: Path, trips: list[bytes], rounds: int) -> dict[str, Any]:
    settings = Settings.build(
        data_dir=data_dir, database_url=db_url, worker="none", operator_tokens=[OPERATOR]
    )
    server, thread, base = start_api(settings)
    try:
        op = httpx.Client(base_url=base, headers={"Authorization": f"Bearer {OPERATOR}"})
        token = op.post("/v1/admin/devices", json={"label": "bench"}).json()["token"]
        import gzip

        import orjson

        bodies = []
        for k in range(rounds):
            for raw in trips:
                doc = orjson.loads(gzip.decompress(raw))
                doc["trip_id"] = f"bench-{k}-{uuid.uuid4().hex[:8]}"
                bodies.append(gzip.compress(orjson.dumps(doc), 6, mtime=0))
        headers = {
            "Authorization": f"Bearer {token}",
            "Content-Type": "application/json",
            "Content-Encoding": "gzip",
        }
        local = threading.local()

        def post(body: bytes) -> float:
            if not hasattr(local, "c"):
                local.c = httpx.Client(base_url=base, headers=headers, timeout=120)
            t = time.perf_counter()
            r = local.c.post("/v1/trips", content=body)
            assert r.status_code == 202, r.text
            return time.perf_counter() - t

        t0 = time.perf_counter()
        with ThreadPoolExecutor(4) as pool:
            latencies = list(pool.map(post, bodies))
        wall = time.perf_counter() - t0
        mb = sum(len(b) for b in bodies) / 1e6
        return {
            "trips": len(bodies),
            "mb": round(mb, 1),
            "seconds": round(wall, 2),
            "trips_per_s": round(len(bodies) / wall, 2),
            "mb_per_s": round(mb / wall, 2),
            "latency": percentiles(latencies),
        }
    finally:
        server.should_exit = True
        thread.join(30)


# --- 2. reads -------------------------------------------------------------------------------


def seed_segments(db: Database, grid_n: int) -> list[str]:
    network = build_network(roads_from_geojson(grid_geojson(grid_n)))
    now = utcnow()
    rng = np.random.default_rng(1)
    with db.unit_of_work() as s:
        imp = store_segments.add_import(s, "geojson", 2 * grid_n, len(network.segments), now)
        store_segments.upsert_segments(s, network.segments, imp, now)
    ids = [seg.segment_id for seg in network.segments]
    for start in range(0, len(network.segments), 1000):
        with db.unit_of_work() as s:
            for seg in network.segments[start : start + 1000]:
                n = int(np.ceil(seg.length_m))
                est = SegmentEstimate(
                    segment_id=seg.segment_id,
                    length_m=seg.length_m,
                    step_m=1.0,
                    grade_deg=rng.normal(0, 2, n).astype(np.float32),
                    spread_deg=np.full(n, 0.2, np.float32),
                    n_obs=np.full(n, 5, np.float32),
                    anchors_deg=np.zeros(max(n // 2, 1), np.float32),
                    n_trips=5,
                    n_sources=5,
                    n_devices=5,
                    method="crh",
                    source_weights={},
                )
                store_segments.save_estimate(
                    s, est, n_devices=5, version="bench", digest="bench", now=now
                )
    return ids


def bench_reads(db_url: str, data_dir: Path, grid_n: int, n_requests: int) -> dict[str, Any]:
    db = Database(db_url)
    ids = seed_segments(db, grid_n)
    db.dispose()
    settings = Settings.build(
        data_dir=data_dir,
        database_url=db_url,
        worker="none",
        operator_tokens=[OPERATOR],
        max_page_size=1000,
    )
    server, thread, base = start_api(settings)
    rng = np.random.default_rng(2)
    try:
        c = httpx.Client(base_url=base, timeout=60)
        for _ in range(20):  # warm up
            c.get(f"/v1/segments/{ids[0]}")
        one = []
        for k in rng.integers(0, len(ids), n_requests):
            t = time.perf_counter()
            r = c.get(f"/v1/segments/{ids[int(k)]}")
            one.append(time.perf_counter() - t)
            assert r.status_code == 200
        box = []
        span = 0.0005 * 5  # 5 x 5 blocks: ~100 segments
        returned = []
        for _ in range(n_requests):
            lon = 7.0 + rng.uniform(0, 0.0005 * (grid_n - 6))
            lat = 43.0 + rng.uniform(0, 0.0005 * (grid_n - 6))
            t = time.perf_counter()
            r = c.get(
                "/v1/segments",
                params={"bbox": f"{lon},{lat},{lon + span},{lat + span}", "limit": 1000},
            )
            box.append(time.perf_counter() - t)
            returned.append(r.json()["numberReturned"])
        return {
            "segments": len(ids),
            "get_segment": percentiles(one),
            "bbox": {**percentiles(box), "mean_features": round(statistics.mean(returned), 1)},
        }
    finally:
        server.should_exit = True
        thread.join(30)


# --- 3. aggregation -------------------------------------------------------------------------


def synthetic_pass(
    trip_id: str, seg_id: str, length_m: float, truth: np.ndarray, rng: np.random.Generator
) -> PassProduct:
    """A pass with the error structure of the paper: gyro drift, noisy sparse anchors."""
    n = int(length_m / 0.2)
    x = np.arange(n) * 0.2
    g = np.interp(x, np.arange(truth.size), truth)
    t = x / 12.0
    gyro = g + 0.5 + 0.02 * t + rng.normal(0, 0.05, n)
    m = int(length_m / 2.0)
    xa = np.arange(m) * 2.0
    ga = np.interp(xa, np.arange(truth.size), truth)
    anchors = ga + rng.normal(0, 0.3, m)
    anchors[rng.random(m) < 0.7] = np.nan
    return PassProduct(
        trip_id=trip_id,
        source_id=f"src{trip_id}",
        segment_id=seg_id,
        direction=1,
        profile_i0=0,
        gyro_deg=gyro.astype(np.float32),
        time_s=t.astype(np.float32),
        moving_time_s=t.astype(np.float32),  # no stops: the moving clock is the clock
        indiv_deg=(g + rng.normal(0, 0.1, n)).astype(np.float32),
        anchor_i0=0,
        anchor_deg=anchors.astype(np.float32),
        dem_grade_deg=(ga + rng.normal(0, 0.5, m)).astype(np.float32),
        similarity=np.full(m, 0.8, np.float32),
        t_start_s=0.0,
        t_end_s=float(t[-1]),
    )


def bench_aggregation(db_url: str, n_segments: int, n_trips: int) -> dict[str, Any]:
    db = Database(db_url)
    grid_n = int(np.ceil(np.sqrt(n_segments / 2))) + 1
    network = build_network(roads_from_geojson(grid_geojson(grid_n, spacing_deg=0.002)))
    segs = network.segments[:n_segments]
    now = utcnow()
    with db.unit_of_work() as s:
        imp = store_segments.add_import(s, "geojson", 2 * grid_n, len(segs), now)
        store_segments.upsert_segments(s, segs, imp, now)
        device = store_devices.create_device(s, "bench", now)[0]
        for k in range(n_trips):
            store_trips.add(
                s,
                TripRow(
                    trip_id=f"agg-{k}",
                    device_id=device.device_id,
                    reported_device_id=f"p{k}",
                    vehicle_id=None,
                    content_type="application/json",
                    raw_gzip=b"",
                    raw_sha256="0",
                    raw_size_bytes=0,
                    status=TripStatus.PROCESSED,
                    attempts=1,
                    created_at=now,
                    updated_at=now,
                ),
            )
    rng = np.random.default_rng(3)
    from app.version import ALGORITHM_VERSION

    truths = {seg.segment_id: np.cumsum(rng.normal(0, 0.05, int(seg.length_m) + 2)) for seg in segs}
    t_write = time.perf_counter()
    for k in range(n_trips):
        passes = [
            synthetic_pass(f"agg-{k}", seg.segment_id, seg.length_m, truths[seg.segment_id], rng)
            for seg in segs
        ]
        fields = store_trips.ResultFields(TripStatus.PROCESSED, None, f"src{k}", 0.0, "none", {})
        with db.unit_of_work() as s:
            changed = store_trips.replace_results(
                s, f"agg-{k}", ALGORITHM_VERSION, fields, passes, now
            )
            store_segments.mark_dirty(s, changed)
    write_s = time.perf_counter() - t_write
    ctx = ProcessingContext.from_settings(Settings.build(database_url=db.url), db)
    t0 = time.perf_counter()
    stats = aggregation.aggregate_dirty(ctx)
    agg_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    again = aggregation.aggregate_segments(ctx, [s.segment_id for s in segs])
    noop_s = time.perf_counter() - t1
    db.dispose()
    return {
        "segments": len(segs),
        "passes_per_segment": n_trips,
        "write_passes_s": round(write_s, 2),
        "aggregate_s": round(agg_s, 2),
        "segments_per_s": round(stats.done / agg_s, 1),
        "updated": stats.updated,
        "noop_rerun_s": round(noop_s, 2),
        "noop_unchanged": again.unchanged,
    }


# --- databases ------------------------------------------------------------------------------


class Databases:
    def __init__(self, tmp: Path, pg_base: str | None) -> None:
        self.tmp = tmp
        self.pg_base = pg_base
        self.created: list[str] = []

    def sqlite(self, name: str) -> str:
        url = f"sqlite:///{self.tmp / (name + '.db')}"
        migrate.upgrade(url)
        return url

    def postgis(self, name: str) -> str:
        assert self.pg_base is not None
        admin = sa.create_engine(self.pg_base, isolation_level="AUTOCOMMIT")
        dbname = f"roadgrade_bench_{name}_{os.getpid()}"
        with admin.connect() as conn:
            conn.execute(sa.text(f'DROP DATABASE IF EXISTS "{dbname}"'))
            conn.execute(sa.text(f'CREATE DATABASE "{dbname}"'))
        admin.dispose()
        self.created.append(dbname)
        url = sa.make_url(self.pg_base).set(database=dbname).render_as_string(False)
        migrate.upgrade(url)
        return url

    def drop_all(self) -> None:
        if not self.created or self.pg_base is None:
            return
        admin = sa.create_engine(self.pg_base, isolation_level="AUTOCOMMIT")
        with admin.connect() as conn:
            for name in self.created:
                conn.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--skip-postgis", action="store_true")
    ap.add_argument("--pg-url", default=os.environ.get("ROADGRADE_TEST_DATABASE_URL", PG_DEFAULT))
    ap.add_argument("--upload-rounds", type=int, default=3, help="times the demo fleet is sent")
    ap.add_argument("--grid", type=int, default=72, help="grid size: 2*n*(n-1) segments")
    ap.add_argument("--requests", type=int, default=500)
    ap.add_argument("--agg-segments", type=int, default=1000)
    ap.add_argument("--agg-trips", type=int, default=20)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench-service.json")
    args = ap.parse_args()

    import logging

    logging.basicConfig(level=logging.WARNING)
    import orjson

    from app.simulation import simulate

    tmp = Path(tempfile.mkdtemp(prefix="roadgrade-bench-"))
    print(f"simulating the demo fleet in {tmp} ...", flush=True)
    simulate("demo", 1, tmp / "world")
    trips = [p.read_bytes() for p in sorted((tmp / "world" / "trips").glob("*.json.gz"))]
    dbs = Databases(tmp, None if args.skip_postgis else args.pg_url)
    results: dict[str, Any] = {}
    backends = ["sqlite"] + ([] if args.skip_postgis else ["postgis"])
    try:
        for backend in backends:
            make = dbs.sqlite if backend == "sqlite" else dbs.postgis
            print(f"[{backend}] uploads ...", flush=True)
            up = bench_uploads(make("uploads"), tmp, trips, args.upload_rounds)
            print(
                f"[{backend}] reads on {2 * args.grid * (args.grid - 1)} segments ...", flush=True
            )
            rd = bench_reads(make("reads"), tmp, args.grid, args.requests)
            print(f"[{backend}] aggregation ...", flush=True)
            ag = bench_aggregation(make("agg"), args.agg_segments, args.agg_trips)
            results[backend] = {"uploads": up, "reads": rd, "aggregation": ag}
            print(orjson.dumps(results[backend], option=orjson.OPT_INDENT_2).decode(), flush=True)
    finally:
        dbs.drop_all()
    results["machine"] = {"cpus": os.cpu_count(), "python": sys.version.split()[0]}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_bytes(orjson.dumps(results, option=orjson.OPT_INDENT_2))
    print(f"written {args.out}")


if __name__ == "__main__":
    main()
