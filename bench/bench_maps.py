"""Map client benchmarks on PostGIS, each through a real client over HTTP (docs/maps.md).

    ./.venv/bin/python bench/bench_maps.py [--segments 100000] [--ogr-segments 10000]
        [--tiles 200] [--out out/bench-maps.json]

1. `ogr2ogr -f GPKG out.gpkg OAPIF:http://HOST/ogc segments` (GDAL's own OAPIF driver) of
   `--ogr-segments` published segments: wall time, and the count in the GeoPackage.
2. Vector tiles on `--segments` published segments (a street grid of ~50 m blocks): p50/p99 of
   GET /v1/tiles/14/x/y.mvt over `--tiles` random z14 tiles inside the grid, and the z8 tile
   that holds all of it (time and size; the z8 feature cap applies).
3. The map page in headless Chromium (SwiftShader WebGL) on the `--ogr-segments` database: time
   from navigation to the first drawn tile of ours (the page's ``data-first-tile-ms``) and to
   the first idle map, in a fresh browser (its GPU process starts for the page) and in a
   browser that has drawn WebGL before (a user's running browser).

The grid and its estimates are written with SQL (generate_series), not the store's functions:
100,000 segments through the ORM would take minutes and measure the seeding, not the reads.
In the ogr2ogr and page database every segment is published; in the tile database the share
`--published` (the others have one device, below k = 3, and go to the roads layer). Mean grades
are random in -6..+6 degrees.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import morecantile
import numpy as np
import sqlalchemy as sa

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.settings import Settings  # noqa: E402
from app.store.codec import encode_f32  # noqa: E402
from bench.bench_service import PG_DEFAULT, Databases, percentiles, start_api  # noqa: E402

SPACING_DEG = 0.001  # default blocks of ~80 m (east-west) by ~110 m (north-south) at 43 deg N
LON0, LAT0 = 7.0, 43.0
CHROMIUM = os.environ.get("ROADGRADE_CHROMIUM", "/usr/bin/chromium")

_SEED = """
WITH imp AS (
    INSERT INTO road_imports (source_format, n_features, n_segments, n_new, created_at)
    VALUES ('bench', 0, 0, 0, now()) RETURNING import_id
), edges AS (
    SELECT 'h' || i || '_' || j AS segment_id, 'row' || i AS road_id,
           ST_SetSRID(ST_MakeLine(ST_MakePoint(:lon0 + j * :d, :lat0 + i * :d),
                                  ST_MakePoint(:lon0 + (j + 1) * :d, :lat0 + i * :d)), 4326) AS geom
    FROM generate_series(0, :n - 1) AS i, generate_series(0, :n - 2) AS j
    UNION ALL
    SELECT 'v' || i || '_' || j, 'col' || i,
           ST_SetSRID(ST_MakeLine(ST_MakePoint(:lon0 + i * :d, :lat0 + j * :d),
                                  ST_MakePoint(:lon0 + i * :d, :lat0 + (j + 1) * :d)), 4326)
    FROM generate_series(0, :n - 1) AS i, generate_series(0, :n - 2) AS j
)
INSERT INTO segments (segment_id, road_id, length_m, oneway, properties, geom, min_lon, min_lat,
                      max_lon, max_lat, import_id, dirty, dirty_gen, clean_gen, updated_at)
SELECT segment_id, road_id, ST_Length(geom::geography), 0, '{}'::json, geom,
       ST_XMin(geom), ST_YMin(geom), ST_XMax(geom), ST_YMax(geom), imp.import_id,
       false, 0, 0, now()
FROM edges, imp
ORDER BY segment_id
LIMIT :limit
"""

_ESTIMATES = """
INSERT INTO segment_estimates (segment_id, algorithm_version, method, length_m, step_m,
    grade_deg, spread_deg, n_obs, anchors_deg, n_trips, n_sources, n_devices, coverage,
    mean_grade_deg, max_grade_deg, source_weights, input_digest, updated_at)
SELECT segment_id, 'bench', 'crh', length_m, 1.0, :grade, :spread, :n_obs, :anchors, 5, 5,
       CASE WHEN random() < :published THEN 5 ELSE 1 END, 1.0, g, g + 0.5, '{}'::json, 'bench',
       now()
FROM (SELECT segment_id, length_m, (random() * 12 - 6) AS g FROM segments) AS s
"""


def seed(
    url: str, n_segments: int, published: float = 1.0, spacing_deg: float = SPACING_DEG
) -> int:
    """A street grid of `n_segments` segments, the fraction `published` of them published
    (5 devices; the others 1); returns how many are published."""
    n = math.ceil((1 + math.sqrt(1 + 2 * n_segments)) / 2)  # 2 n (n - 1) >= n_segments
    blob = encode_f32(np.full(50, 1.0, np.float32))
    engine = sa.create_engine(url)
    with engine.begin() as conn:
        params = {"n": n, "d": spacing_deg, "lon0": LON0, "lat0": LAT0, "limit": n_segments}
        conn.execute(sa.text(_SEED), params)
        conn.execute(
            sa.text(_ESTIMATES),
            {"grade": blob, "spread": blob, "n_obs": blob, "anchors": blob, "published": published},
        )
    with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
        for table in ("segments", "segment_estimates", "map_lines"):  # what autovacuum would do
            conn.execute(sa.text(f"VACUUM ANALYZE {table}"))
        query = "SELECT count(*) FROM segment_estimates WHERE n_devices >= 3"
        count = int(conn.execute(sa.text(query)).scalar() or 0)
    engine.dispose()
    return count


def serve(url: str, tmp: Path) -> tuple[Any, Any, str]:
    settings = Settings.build(data_dir=tmp, database_url=url, worker="none", min_devices=3)
    return start_api(settings)


def bench_ogr2ogr(base: str, tmp: Path, expected: int) -> dict[str, Any]:
    """The issue's command as is (GDAL 3.6 asks 10 features a page), and with GDAL's
    documented open option PAGE_SIZE=1000."""
    ogr2ogr = shutil.which("ogr2ogr")
    if ogr2ogr is None:
        return {"skipped": "ogr2ogr not found (apt-get install gdal-bin)"}
    out = tmp / "segments.gpkg"
    runs: dict[str, Any] = {"segments": expected}
    for name, extra in (("default", []), ("page_size_1000", ["-oo", "PAGE_SIZE=1000"])):
        out.unlink(missing_ok=True)
        cmd = [ogr2ogr, "-f", "GPKG", str(out), f"OAPIF:{base}/ogc", "segments", *extra]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, timeout=600)
        seconds = time.perf_counter() - t0
        with sqlite3.connect(out) as gpkg:
            count = int(gpkg.execute("SELECT count(*) FROM segments").fetchone()[0])
        shown = ["ogr2ogr", "-f", "GPKG", "out.gpkg", "OAPIF:http://HOST/ogc", "segments", *extra]
        runs[name] = {"command": " ".join(shown), "written": count, "seconds": round(seconds, 2)}
    return runs


def bench_tiles(base: str, n_segments: int, n_tiles: int, spacing_deg: float) -> dict[str, Any]:
    tms = morecantile.tms.get("WebMercatorQuad")
    side = math.ceil((1 + math.sqrt(1 + 2 * n_segments)) / 2) * spacing_deg
    west, south, east, north = LON0, LAT0, LON0 + side, LAT0 + side
    z14 = list(tms.tiles(west, south, east, north, [14]))
    rng = np.random.default_rng(4)
    picks = [z14[int(k)] for k in rng.integers(0, len(z14), n_tiles)]
    c = httpx.Client(base_url=base, timeout=60)
    for t in picks[:10]:  # warm up
        c.get(f"/v1/tiles/{t.z}/{t.x}/{t.y}.mvt")
    import mapbox_vector_tile

    times, sizes, counts = [], [], []
    for t in picks:
        t0 = time.perf_counter()
        r = c.get(f"/v1/tiles/{t.z}/{t.x}/{t.y}.mvt")
        times.append(time.perf_counter() - t0)
        assert r.status_code == 200
        sizes.append(len(r.content))
        counts.append(
            sum(len(la["features"]) for la in mapbox_vector_tile.decode(r.content).values())
        )
    mid_lon, mid_lat = (west + east) / 2, (south + north) / 2
    (low,) = list(tms.tiles(mid_lon, mid_lat, mid_lon, mid_lat, [8]))
    low_times = []
    for _ in range(5):
        t0 = time.perf_counter()
        r = c.get(f"/v1/tiles/{low.z}/{low.x}/{low.y}.mvt")
        low_times.append(time.perf_counter() - t0)
    layers = mapbox_vector_tile.decode(r.content)
    return {
        "z14": {
            **percentiles(times),
            "tiles_in_grid": len(z14),
            "mean_kb": round(np.mean(sizes) / 1e3, 1),
        },
        "z8": {
            "tile": f"{low.z}/{low.x}/{low.y}",
            "median_ms": round(float(np.median(low_times)) * 1000, 1),
            "max_ms": round(max(low_times) * 1000, 1),
            "kb": round(len(r.content) / 1e3, 1),
            "features": {name: len(layer["features"]) for name, layer in layers.items()},
        },
    }


WARM_UP_HTML = (
    "<canvas id=c></canvas><script>"
    "document.getElementById('c').getContext('webgl').clear(0);</script>"
)


def _first_tile(page: Any, base: str) -> tuple[float, float]:
    """(ms from navigation to the first drawn tile of ours, ms to the idle map)."""
    t0 = time.perf_counter()
    page.goto(f"{base}/", wait_until="commit")
    page.wait_for_selector("body[data-first-tile-ms]", state="attached", timeout=60_000)
    first = float(page.get_attribute("body", "data-first-tile-ms") or "nan")
    page.wait_for_selector("body[data-loaded='true']", state="attached", timeout=60_000)
    return first, (time.perf_counter() - t0) * 1000


def bench_page(base: str, tmp: Path, runs: int = 3) -> dict[str, Any]:
    """Each run: a fresh browser whose first page is the map (cold: Chromium starts its GPU
    process and SwiftShader for the page's WebGL context), then the same map in a new tab of
    a browser that has drawn WebGL before, in another tab already closed (warm: as in a
    browser the user already runs)."""
    from playwright.sync_api import sync_playwright

    from tests.service.test_svc_map_browser import CHROMIUM_ARGS

    cold, cold_idle, warm, warm_idle = [], [], [], []
    with sync_playwright() as p:
        for _ in range(runs):
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                page = browser.new_page(viewport={"width": 1400, "height": 850})
                first, idle = _first_tile(page, base)
                cold.append(first)
                cold_idle.append(idle)
                page.screenshot(path=str(tmp / "bench-page.png"))
                page.close()
            finally:
                browser.close()
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                other = browser.new_page()
                other.set_content(WARM_UP_HTML)
                other.close()
                page = browser.new_page(viewport={"width": 1400, "height": 850})
                first, idle = _first_tile(page, base)
                warm.append(first)
                warm_idle.append(idle)
            finally:
                browser.close()

    def summary(values: list[float]) -> dict[str, float]:
        return {"median": round(float(np.median(values))), "max": round(max(values))}

    return {
        "runs": runs,
        "first_tile_ms": summary(cold),
        "idle_ms": summary(cold_idle),
        "warm_browser_first_tile_ms": summary(warm),
        "warm_browser_idle_ms": summary(warm_idle),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--pg-url", default=os.environ.get("ROADGRADE_TEST_DATABASE_URL", PG_DEFAULT))
    ap.add_argument("--segments", type=int, default=100_000)
    ap.add_argument("--ogr-segments", type=int, default=10_000)
    ap.add_argument("--tiles", type=int, default=200)
    ap.add_argument("--spacing-deg", type=float, default=SPACING_DEG, help="grid block size")
    ap.add_argument(
        "--published", type=float, default=0.5, help="share of the tile grid that is published"
    )
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench-maps.json")
    args = ap.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="roadgrade-bench-maps-"))
    dbs = Databases(tmp, args.pg_url)
    results: dict[str, Any] = {
        "machine": f"{os.cpu_count()} cores",
        "load_average_at_start": os.getloadavg()[0],
    }
    try:
        small = dbs.postgis("maps10k")
        t0 = time.perf_counter()
        n_small = seed(small, args.ogr_segments)
        print(f"seeded {n_small} segments in {time.perf_counter() - t0:.1f} s", flush=True)
        server, thread, base = serve(small, tmp)
        try:
            results["ogr2ogr"] = bench_ogr2ogr(base, tmp, n_small)
            print("ogr2ogr", results["ogr2ogr"], flush=True)
            results["page"] = {"segments": n_small, **bench_page(base, tmp)}
            print("page", results["page"], flush=True)
        finally:
            server.should_exit = True
            thread.join(30)
        big = dbs.postgis("maps100k")
        t0 = time.perf_counter()
        n_big = seed(big, args.segments, args.published, args.spacing_deg)
        print(f"seeded {n_big} segments in {time.perf_counter() - t0:.1f} s", flush=True)
        server, thread, base = serve(big, tmp)
        try:
            results["tiles"] = {
                "segments": args.segments,
                "published": n_big,
                "spacing_deg": args.spacing_deg,
                **bench_tiles(base, args.segments, args.tiles, args.spacing_deg),
            }
            print("tiles", results["tiles"], flush=True)
        finally:
            server.should_exit = True
            thread.join(30)
    finally:
        dbs.drop_all()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2))
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
