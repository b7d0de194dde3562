"""Sustained uploads of 10-minute trips on PostGIS, with wrk; zero errors and zero lost trips.

    ./.venv/bin/python bench/load/uploads.py [--duration-s 300] [--connections 4]
        [--api-workers 2] [--devices 64] [--max-requests 20000]

1. Simulates one ~10-minute trip (a 6 km loop of the simulator, phone at 200 Hz, OBD-II).
2. Starts the API (uvicorn, `--api-workers` processes, worker=none: this measures ingest, the
   processing runs in Celery workers elsewhere) on a fresh PostGIS database and registers
   `--devices` devices (uploads rotate over them; each stays under its rate limit).
3. Runs `wrk` for `--duration-s` with `--connections` connections; every request is a distinct
   trip (see uploads.lua).
4. Checks that every 202 is a stored trip with its full body (zero lost) and that no request
   failed (zero errors), and prints uploads/s, MB/s and the latency percentiles.

Results: out/load/uploads.json.
"""

from __future__ import annotations

import gzip
import hashlib
import struct
import sys
import tempfile
import time
import uuid
from dataclasses import replace
from pathlib import Path
from typing import Any

import orjson
import sqlalchemy as sa

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import (
    api_process,
    new_devices,
    postgis_database,
    run_wrk,
    write_result,
    wrk_arguments,
)

from app.simulation import generate, get_scenario
from app.trips.write import trip_to_bytes


def ten_minute_trip() -> dict[str, Any]:
    demo = get_scenario("demo")
    scenario = replace(
        demo,
        name="load",
        world=replace(demo.world, loop_length_m=6000.0),
        fleet=replace(demo.fleet, n_trips=1, n_vehicles=1, reverse_fraction=0.0),
    )
    trip = generate(scenario, 5).trips[0]
    doc = orjson.loads(trip_to_bytes(trip.doc))
    doc["duration_s"] = trip.meta["duration_s"]
    return dict(doc)


def prepare(folder: Path, doc: dict[str, Any], n: int, run: str) -> tuple[int, int]:
    """prefixes.bin (n small gzip members, length-prefixed) and rest.bin; returns the sizes of
    one upload as transferred and decompressed."""
    body = {k: v for k, v in doc.items() if k not in ("trip_id", "duration_s")}
    rest_json = orjson.dumps(body)[1:]  # without its "{": the prefix opens the object
    rest = gzip.compress(rest_json, 6, mtime=0)
    (folder / "rest.bin").write_bytes(rest)
    with (folder / "prefixes.bin").open("wb") as fh:
        for k in range(n):
            prefix = gzip.compress(f'{{"trip_id":"load-{run}-{k:06d}",'.encode(), 6, mtime=0)
            fh.write(struct.pack(">I", len(prefix)) + prefix)
    first = f'{{"trip_id":"load-{run}-000000",'.encode()
    return len(gzip.compress(first, 6, mtime=0)) + len(rest), len(rest_json) + len(first)


def main() -> None:
    ap = wrk_arguments(__doc__, duration_s=300, connections=4, api_workers=2)
    ap.add_argument("--devices", type=int, default=64)
    ap.add_argument("--max-requests", type=int, default=20_000)
    args = ap.parse_args()

    print("simulating a 10-minute trip ...", flush=True)
    doc = ten_minute_trip()
    run = uuid.uuid4().hex[:6]
    with tempfile.TemporaryDirectory(prefix="roadgrade-load-") as tmp:
        folder = Path(tmp)
        wire_bytes, json_bytes = prepare(folder, doc, args.max_requests, run)
        print(
            f"trip of {doc['duration_s']:.0f} s: {wire_bytes / 1e6:.2f} MB gzip, "
            f"{json_bytes / 1e6:.1f} MB JSON",
            flush=True,
        )
        with (
            postgis_database("uploads") as url,
            api_process(
                {"ROADGRADE_DATABASE_URL": url, "ROADGRADE_WORKER": "none"},
                workers=args.api_workers,
            ) as base,
        ):
            (folder / "tokens.txt").write_text("\n".join(new_devices(base, args.devices)) + "\n")
            print(
                f"wrk: {args.connections} connections for {args.duration_s} s "
                f"(API: {args.api_workers} uvicorn processes, PostGIS) ...",
                flush=True,
            )
            t0 = time.monotonic()
            figures = run_wrk(
                f"{base}",
                Path(__file__).with_name("uploads.lua"),
                duration_s=args.duration_s,
                connections=args.connections,
                env={"LOAD_DIR": str(folder), "LOAD_MAX_REQUESTS": str(args.max_requests)},
            )
            wall = time.monotonic() - t0
            engine = sa.create_engine(url)
            with engine.connect() as conn:
                stored, distinct, sizes = conn.execute(
                    sa.text(
                        "SELECT count(*), count(DISTINCT raw_sha256), count(DISTINCT "
                        "raw_size_bytes) FROM trips WHERE trip_id LIKE :p AND status = 'queued'"
                    ),
                    {"p": f"load-{run}-%"},
                ).one()
                sample = conn.execute(
                    sa.text("SELECT raw_gzip, raw_sha256 FROM trips LIMIT 1")
                ).one()
            engine.dispose()
    statuses = figures.get("script", {})
    accepted = int(statuses.get("202", 0))
    body = gzip.decompress(sample[0])
    intact = hashlib.sha256(body).hexdigest() == sample[1] and len(body) == json_bytes
    result = {
        "trip_duration_s": round(doc["duration_s"], 1),
        "upload_mb": round(wire_bytes / 1e6, 2),
        "connections": args.connections,
        "api_workers": args.api_workers,
        "duration_s": figures.get("seconds", wall),
        "uploads": accepted,
        "uploads_per_s": round(accepted / figures.get("seconds", wall), 2),
        "mb_per_s": round(accepted * wire_bytes / 1e6 / figures.get("seconds", wall), 2),
        "p50_ms": figures.get("p50_ms"),
        "p90_ms": figures.get("p90_ms"),
        "p99_ms": figures.get("p99_ms"),
        "statuses": statuses,
        "socket_errors": figures["socket_errors"],
        "errors": figures["socket_errors"] + figures["non_2xx"],
        # wrk stops with requests in flight: their trips may be stored without wrk counting
        # the 202 (a client would retry them and get "duplicate"); lost means acknowledged and
        # not stored
        "stored": int(stored),
        "lost": max(0, accepted - int(stored)),
        "distinct_bodies": int(distinct),
        "one_size": int(sizes) == 1,
        "body_intact": intact,
    }
    path = write_result("uploads", {**result, "wrk": figures["wrk"]})
    print(orjson.dumps(result, option=orjson.OPT_INDENT_2).decode())
    print(f"written {path}")
    if result["errors"] or result["lost"] or not intact:
        raise SystemExit("FAILED: errors or lost trips")


if __name__ == "__main__":
    main()
