"""Read load on GET /v1/segments with 100,000 published segments on PostGIS, with wrk.

    ./.venv/bin/python bench/load/reads.py [--grid 225] [--duration-s 60] [--connections 8]
        [--api-workers 2] [--span-blocks 5]

Seeds a street grid of 2 * grid * (grid - 1) segments (225: 100,800) with published estimates
(synthetic profiles; the read path does not care how they were computed), starts the API
(uvicorn, `--api-workers` processes) and runs wrk on random bbox windows of `--span-blocks`
blocks (5: about 60 segments per answer), without and with profiles. Prints requests/s and the
latency percentiles; results in out/load/reads.json.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import orjson

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from bench_service import seed_segments  # noqa: E402
from common import api_process, postgis_database, run_wrk, write_result, wrk_arguments  # noqa: E402

from app.store import Database  # noqa: E402

SPACING_DEG = 0.0005  # bench_service.grid_geojson's default


def main() -> None:
    ap = wrk_arguments(__doc__, grid=225, duration_s=60, connections=8, api_workers=2)
    ap.add_argument("--span-blocks", type=int, default=5)
    args = ap.parse_args()

    n_segments = 2 * args.grid * (args.grid - 1)
    with postgis_database("reads") as url:
        print(f"seeding {n_segments} published segments on PostGIS ...", flush=True)
        t0 = time.monotonic()
        db = Database(url)
        seed_segments(db, args.grid)
        db.dispose()
        seed_s = time.monotonic() - t0
        result: dict[str, object] = {
            "segments": n_segments,
            "seed_s": round(seed_s, 1),
            "api_workers": args.api_workers,
            "connections": args.connections,
        }
        env = {
            "ROADGRADE_DATABASE_URL": url,
            "ROADGRADE_WORKER": "none",
            "ROADGRADE_MIN_DEVICES": "3",
            "ROADGRADE_MAX_PAGE_SIZE": "1000",
        }
        with api_process(env, workers=args.api_workers) as base:
            for profile in ("false", "true"):
                print(f"wrk: bbox reads, profile={profile}, {args.duration_s} s ...", flush=True)
                figures = run_wrk(
                    base,
                    HERE / "reads.lua",
                    duration_s=args.duration_s,
                    connections=args.connections,
                    env={
                        "READ_SPAN_DEG": str(args.span_blocks * SPACING_DEG),
                        "READ_EXTENT_DEG": str((args.grid - 1) * SPACING_DEG),
                        "READ_PROFILE": profile,
                    },
                )
                counts = figures.get("script", {})
                ok = int(counts.get("200", 0))
                result[f"profile_{profile}"] = {
                    "requests_per_s": figures["requests_per_s"],
                    "p50_ms": figures.get("p50_ms"),
                    "p90_ms": figures.get("p90_ms"),
                    "p99_ms": figures.get("p99_ms"),
                    "requests": figures.get("requests"),
                    "errors": figures["socket_errors"] + figures["non_2xx"],
                    "mean_features": round(int(counts.get("features", 0)) / max(ok, 1), 1),
                    "wrk": figures["wrk"],
                }
    path = write_result("reads", result)
    print(orjson.dumps(result, option=orjson.OPT_INDENT_2).decode())
    print(f"written {path}")


if __name__ == "__main__":
    main()
