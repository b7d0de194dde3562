"""Aggregation cost as the work grows, on PostGIS, through app.processing (store + the core's CRH).

    ./.venv/bin/python bench/load/aggregation.py [--trips 1,10,100,1000]
        [--segments 100,1000,10000] [--passes 3] [--dirty 100]

1. Trips on one segment: the time of one segment's aggregation (load its passes, CRH, store the
   estimate) with 1, 10, 100 and 1,000 passes on it.
2. Segments: the periodic job (`aggregate_dirty`) over 100 ... N dirty segments with `--passes`
   passes each; then, at every size, the incremental case: one new trip touching `--dirty`
   segments makes only those dirty, and the next run costs what `--dirty` segments cost,
   whatever the network's size (up to 10,000 segments also the operator's full re-run with
   nothing changed: a digest check per segment).

Each figure comes with its growth ratio to the previous size (linear growth: a ratio equal to
the size ratio). Passes are synthetic (a known grade plus gyro drift and sparse noisy anchors,
bench_service.synthetic_pass). Results: out/load/aggregation.json.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import orjson

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from bench_service import grid_geojson, synthetic_pass  # noqa: E402
from common import postgis_database, write_result  # noqa: E402

from app.processing import aggregation  # noqa: E402
from app.processing.context import ProcessingContext  # noqa: E402
from app.roads import build_network, roads_from_geojson  # noqa: E402
from app.settings import Settings  # noqa: E402
from app.store import Database, TripStatus, utcnow  # noqa: E402
from app.store import devices as store_devices  # noqa: E402
from app.store import segments as store_segments  # noqa: E402
from app.store import trips as store_trips  # noqa: E402
from app.store.models import TripRow  # noqa: E402
from app.version import ALGORITHM_VERSION  # noqa: E402


def context(db: Database) -> ProcessingContext:
    return ProcessingContext.from_settings(Settings.build(database_url=db.url), db)


def network(n_segments: int, spacing_deg: float = 0.002) -> list[Any]:
    grid_n = int(np.ceil(np.sqrt(n_segments / 2))) + 1
    net = build_network(roads_from_geojson(grid_geojson(grid_n, spacing_deg=spacing_deg)))
    return list(net.segments[:n_segments])


def store_network(db: Database, segs: list[Any]) -> None:
    now = utcnow()
    with db.unit_of_work() as s:
        imp = store_segments.add_import(s, "geojson", 0, len(segs), now)
        store_segments.upsert_segments(s, segs, imp, now)


def add_trip(
    db: Database,
    trip_id: str,
    segs: list[Any],
    truths: dict[str, np.ndarray],
    rng: np.random.Generator,
) -> None:
    """A processed trip with one synthetic pass on each of `segs` (its own device)."""
    now = utcnow()
    with db.unit_of_work() as s:
        device = store_devices.create_device(s, trip_id, now)[0]
        store_trips.add(
            s,
            TripRow(
                trip_id=trip_id,
                device_id=device.device_id,
                reported_device_id=trip_id,
                vehicle_id=None,
                content_type="application/json",
                raw_gzip=b"",
                raw_sha256=trip_id,
                raw_size_bytes=0,
                status=TripStatus.PROCESSED,
                attempts=1,
                created_at=now,
                updated_at=now,
            ),
        )
        passes = [
            synthetic_pass(trip_id, seg.segment_id, seg.length_m, truths[seg.segment_id], rng)
            for seg in segs
        ]
        fields = store_trips.ResultFields(TripStatus.PROCESSED, None, trip_id, 0.0, "none", {})
        changed = store_trips.replace_results(s, trip_id, ALGORITHM_VERSION, fields, passes, now)
        store_segments.mark_dirty(s, changed)


def truths_for(segs: list[Any], rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {seg.segment_id: np.cumsum(rng.normal(0, 0.05, int(seg.length_m) + 2)) for seg in segs}


def ratio(values: list[float], sizes: list[int]) -> list[float | None]:
    out: list[float | None] = [None]
    for i in range(1, len(values)):
        out.append(round(values[i] / values[i - 1], 2) if values[i - 1] > 0 else None)
    return out


def trips_on_one_segment(counts: list[int]) -> dict[str, Any]:
    rows = []
    with postgis_database("agg_trips") as url:
        db = Database(url)
        segs = network(len(counts))
        store_network(db, segs)
        rng = np.random.default_rng(1)
        truths = truths_for(segs, rng)
        for seg, k in zip(segs, counts, strict=True):
            for j in range(k):
                add_trip(db, f"t{k}-{j}", [seg], truths, rng)
        ctx = context(db)
        for seg, k in zip(segs, counts, strict=True):
            times = []
            for _ in range(3 if k <= 100 else 1):
                with db.unit_of_work() as s:
                    store_segments.delete_estimate(s, seg.segment_id)
                t0 = time.perf_counter()
                assert aggregation.aggregate_one(ctx, seg.segment_id) == "updated"
                times.append(time.perf_counter() - t0)
            rows.append({"trips": k, "seconds": round(min(times), 4), "length_m": seg.length_m})
            print(f"  {k:5d} trips on one segment: {min(times) * 1000:8.1f} ms", flush=True)
        db.dispose()
    for row, r in zip(rows, ratio([r["seconds"] for r in rows], counts), strict=True):
        row["ratio_to_previous"] = r
    return {"rows": rows}


def many_segments(
    sizes: list[int], passes: int, dirty: int, partial: dict[str, Any]
) -> dict[str, Any]:
    rows: list[dict[str, Any]] = []
    for n in sizes:
        with postgis_database(f"agg_{n}") as url:
            db = Database(url)
            segs = network(n)
            store_network(db, segs)
            rng = np.random.default_rng(2)
            truths = truths_for(segs, rng)
            t0 = time.perf_counter()
            for j in range(passes):
                add_trip(db, f"trip-{j}", segs, truths, rng)
            write_s = time.perf_counter() - t0
            ctx = context(db)
            t0 = time.perf_counter()
            stats = aggregation.aggregate_dirty(ctx)
            agg_s = time.perf_counter() - t0
            assert stats.updated == n, stats
            rows.append(
                {
                    "segments": n,
                    "passes_per_segment": passes,
                    "write_passes_s": round(write_s, 2),
                    "aggregate_s": round(agg_s, 3),
                    "segments_per_s": round(n / agg_s, 1),
                }
            )
            print(f"  {n:6d} segments: {agg_s:8.2f} s ({n / agg_s:.0f} segments/s)", flush=True)
            partial["segments"] = {"rows": rows}
            write_result("aggregation", partial)  # a long run keeps what it has measured
            # incremental: a new trip on `dirty` segments makes only those dirty
            add_trip(db, "late-trip", segs[:dirty], truths, rng)
            t0 = time.perf_counter()
            inc = aggregation.aggregate_dirty(ctx)
            inc_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            aggregation.aggregate_dirty(ctx)
            clean_s = time.perf_counter() - t0
            rows[-1].update(
                dirty_segments=dirty,
                dirty_run_s=round(inc_s, 3),
                dirty_updated=inc.updated,
                nothing_dirty_run_s=round(clean_s, 4),
            )
            print(
                f"          {dirty} dirty of {n}: {inc_s:.2f} s; nothing dirty: "
                f"{clean_s * 1000:.1f} ms",
                flush=True,
            )
            if n <= 10_000:
                # the operator's "re-aggregate everything" with nothing changed: a digest
                # check per segment, no write
                t0 = time.perf_counter()
                again = aggregation.aggregate_segments(ctx, [s.segment_id for s in segs])
                rows[-1]["full_rerun_unchanged_s"] = round(time.perf_counter() - t0, 2)
                assert again.unchanged == n
            partial["segments"] = {"rows": rows}
            write_result("aggregation", partial)
            db.dispose()
    for row, r in zip(rows, ratio([r["aggregate_s"] for r in rows], sizes), strict=True):
        row["ratio_to_previous"] = r
    return {"rows": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--trips", default="1,10,100,1000")
    ap.add_argument("--segments", default="100,1000,10000")
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--dirty", type=int, default=100)
    args = ap.parse_args()
    trips = [int(x) for x in args.trips.split(",")]
    sizes = [int(x) for x in args.segments.split(",")]
    print("trips on one segment ...", flush=True)
    result = {"trips_on_one_segment": trips_on_one_segment(trips)}
    print("segments ...", flush=True)
    result["segments"] = many_segments(sizes, args.passes, min(args.dirty, sizes[0]), result)
    path = write_result("aggregation", result)
    print(orjson.dumps(result, option=orjson.OPT_INDENT_2).decode())
    print(f"written {path}")


if __name__ == "__main__":
    main()
