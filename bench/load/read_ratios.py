"""Reads as ratios to their anchors, measured in the same run, on PostGIS.

    ./.venv/bin/python bench/load/read_ratios.py [--grid 100] [--duration-s 15]
        [--connections 32] [--paths 400] [--span-blocks 5] [--rounds 3]

Seeds a street grid of 2 * grid * (grid - 1) published segments (bench_service.seed_segments;
100: 19,800, 225: 100,800), starts the API (one uvicorn process), records the bytes it answers
for `--paths` paths of each kind (one segment with its profile; a bbox page of `--span-blocks`
blocks with and without profiles), then runs wrk on each kind against

- the API, and
- the anchor: a plain FastAPI app under the same uvicorn answering each recorded path with the
  same bytes (bench/load/anchor_app.py),

in turns (API, anchor, API, anchor, ... `--rounds` times per kind, both servers up, so that a
change in the machine's load moves both alike), and reports the medians of the API's
requests/s and latency as a ratio to the anchor's. A second anchor, for
the bbox pages: the page's row statement run raw (psycopg, no SQLAlchemy, no HTTP), one after
the other, against the same pages fetched one after the other through the API. Results:
out/load/read_ratios.json. Nothing here is a pass/fail threshold.

The API runs with its defaults unless `--api-env` says otherwise: on PostgreSQL that includes
the read memo (`ROADGRADE_READ_MEMO_MB`, app/store/memo.py), whose share of hits during each
API round is reported beside its figures (`memo_hit_share`); `--api-env
ROADGRADE_READ_MEMO_MB=0` measures every read going to the database.
"""

from __future__ import annotations

import argparse
import base64
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psycopg
from sqlalchemy import text

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from bench_service import seed_segments  # noqa: E402
from common import (  # noqa: E402
    OPERATOR,
    OUT,
    api_process,
    postgis_database,
    run_wrk,
    write_result,
    wrk_arguments,
)

from app.api.params import parse_bbox  # noqa: E402
from app.store import Database  # noqa: E402
from app.store import features as store_features  # noqa: E402
from app.store import segments as store_segments  # noqa: E402

SPACING_DEG = 0.0005  # bench_service.grid_geojson's default
MIN_DEVICES = 3


def record_paths(base: str, ids: list[str], args: argparse.Namespace) -> dict[str, list[str]]:
    rng = np.random.default_rng(7)
    extent = (args.grid - 1) * SPACING_DEG
    span = args.span_blocks * SPACING_DEG
    chosen = rng.choice(len(ids), size=min(args.paths, len(ids)), replace=False)
    kinds: dict[str, list[str]] = {"segment": [f"/v1/segments/{ids[i]}" for i in chosen]}
    for profile in ("false", "true"):
        paths = []
        for _ in range(args.paths):
            lon, lat = 7.0 + rng.random() * (extent - span), 43.0 + rng.random() * (extent - span)
            paths.append(
                f"/v1/segments?bbox={lon:.6f},{lat:.6f},{lon + span:.6f},{lat + span:.6f}"
                f"&limit=1000&profile={profile}"
            )
        kinds[f"bbox_profile_{profile}"] = paths
    return kinds


def fetch_all(base: str, paths: list[str]) -> tuple[dict[str, str], list[float]]:
    """The body of each path (base64) and the time of each request, one after the other."""
    bodies: dict[str, str] = {}
    times: list[float] = []
    with httpx.Client(base_url=base, timeout=60) as c:
        for path in paths:
            t = time.perf_counter()
            r = c.get(path)
            times.append(time.perf_counter() - t)
            assert r.status_code == 200, (path, r.status_code)
            bodies[path] = base64.b64encode(r.content).decode("ascii")
    return bodies, times


def raw_sql_times(url: str, paths: list[str], with_profile: bool) -> list[float]:
    """The bbox page's statement, compiled once per page with its values, run by psycopg."""
    db = Database(url)
    dsn = url.replace("postgresql+psycopg://", "postgresql://")
    times: list[float] = []
    with db.reading() as session, psycopg.connect(dsn, autocommit=True) as conn:
        for path in paths:
            raw_bbox = path.split("bbox=")[1].split("&")[0]
            bbox = parse_bbox(raw_bbox, max_area_deg2=1.0)
            stmt, params = store_features.bbox_statement(
                session, bbox, MIN_DEVICES, None, 1000, with_profile
            )
            literal = stmt.params(params)
            sql = str(literal.compile(session.get_bind(), compile_kwargs={"literal_binds": True}))
            t = time.perf_counter()
            conn.execute(sql).fetchall()
            times.append(time.perf_counter() - t)
    db.dispose()
    return times


def wrk_figures(base: str, paths_file: Path, args: argparse.Namespace) -> dict[str, Any]:
    f = run_wrk(
        base,
        HERE / "paths.lua",
        duration_s=args.duration_s,
        connections=args.connections,
        env={"READ_PATHS": str(paths_file)},
    )
    return {k: f.get(k) for k in ("requests_per_s", "p50_ms", "p90_ms", "p99_ms", "non_2xx")}


def memo_counts(base: str) -> dict[str, Any] | None:
    """The API process's read-memo counters (`/v1/admin/stats`), None when it has none."""
    r = httpx.get(f"{base}/v1/admin/stats", headers={"Authorization": f"Bearer {OPERATOR}"})
    r.raise_for_status()
    memo: dict[str, Any] | None = r.json().get("read_memo")
    return memo


def memo_share(before: dict[str, Any] | None, after: dict[str, Any] | None) -> dict[str, Any]:
    """Hits and misses of the memo between two `memo_counts`, and the share of hits."""
    if before is None or after is None:
        return {"memo": "off"}
    hits, misses = after["hits"] - before["hits"], after["misses"] - before["misses"]
    return {
        "memo_hits": hits,
        "memo_misses": misses,
        "memo_hit_share": round(hits / max(hits + misses, 1), 4),
        "memo_size_bytes": after["size_bytes"],
    }


def median_figures(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The median of each figure over the rounds, and the rounds themselves."""
    out: dict[str, Any] = {
        k: statistics.median(r[k] for r in runs)
        for k in ("requests_per_s", "p50_ms", "p90_ms", "p99_ms")
    }
    out["non_2xx"] = sum(r.get("non_2xx") or 0 for r in runs)
    if all("memo_hit_share" in r for r in runs):
        out["memo_hit_share"] = statistics.median(r["memo_hit_share"] for r in runs)
    out["rounds"] = runs
    return out


def main() -> None:
    ap = wrk_arguments(__doc__, grid=100, duration_s=15, connections=32)
    ap.add_argument("--paths", type=int, default=400)
    ap.add_argument("--span-blocks", type=int, default=5)
    ap.add_argument(
        "--rounds", type=int, default=3, help="wrk runs per server and kind, taken in turns"
    )
    ap.add_argument(
        "--keep-database",
        action="store_true",
        help="keep the seeded database (roadgrade_load_ratios_grid<N>) and use it again next time",
    )
    ap.add_argument(
        "--baseline-root",
        type=Path,
        help="also measure the API of this source tree (e.g. `git archive main` unpacked) on "
        "the same database and paths",
    )
    ap.add_argument(
        "--api-env",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a setting of the API process (repeatable), e.g. ROADGRADE_API_THREADS=8",
    )
    args = ap.parse_args()
    n_segments = 2 * args.grid * (args.grid - 1)
    OUT.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {"segments": n_segments, "connections": args.connections}
    name = f"ratios_grid{args.grid}" if args.keep_database else "ratios"
    with postgis_database(name, keep=args.keep_database) as url:
        t0 = time.monotonic()
        db = Database(url)
        with db.unit_of_work(write=False) as s:
            ids = store_segments.all_ids(s)
            n_features = s.execute(text("SELECT count(*) FROM segment_features")).scalar()
        if len(ids) != n_segments or n_features != n_segments:
            print(f"seeding {n_segments} published segments on PostGIS ...", flush=True)
            seed_segments(db, args.grid)
            with db.unit_of_work(write=False) as s:
                ids = store_segments.all_ids(s)
        db.dispose()
        result["seed_s"] = round(time.monotonic() - t0, 1)
        env = {
            "ROADGRADE_DATABASE_URL": url,
            "ROADGRADE_WORKER": "none",
            "ROADGRADE_MIN_DEVICES": str(MIN_DEVICES),
            "ROADGRADE_MAX_PAGE_SIZE": "1000",
            **dict(item.split("=", 1) for item in args.api_env),
        }
        result["api_env"] = args.api_env
        bodies: dict[str, str] = {}
        api: dict[str, Any] = {}
        anchor: dict[str, Any] = {}
        files: dict[str, Path] = {}
        with api_process(env, workers=1) as base:
            kinds = record_paths(base, ids, args)
            for kind, paths in kinds.items():
                got, times = fetch_all(base, paths)
                bodies.update(got)
                api[f"{kind}_sequential_ms"] = round(1000 * statistics.median(times), 2)
                files[kind] = OUT / f"paths_{kind}.txt"
                files[kind].write_text("\n".join(paths) + "\n")
            anchor_file = OUT / "anchor_bodies.json"
            anchor_file.write_text(json.dumps(bodies))
            # both servers up at once, measured in turns (API, anchor, API, anchor, ...) for
            # each kind, so that a change in the machine's load moves both alike; medians
            with api_process(
                {"ANCHOR_BODIES": str(anchor_file)}, factory="anchor_app:create_app"
            ) as a:
                for kind in kinds:
                    rounds: dict[str, list[dict[str, Any]]] = {"api": [], "anchor": []}
                    for r in range(args.rounds):
                        for who, server in (("api", base), ("anchor", a)):
                            print(f"wrk: {who}, {kind}, round {r + 1}, {args.duration_s} s")
                            before = memo_counts(base) if who == "api" else None
                            figures = wrk_figures(server, files[kind], args)
                            if who == "api":
                                figures.update(memo_share(before, memo_counts(base)))
                            rounds[who].append(figures)
                    api[kind] = median_figures(rounds["api"])
                    anchor[kind] = median_figures(rounds["anchor"])
        baseline: dict[str, Any] = {}
        if args.baseline_root is not None:
            with api_process(env, root=args.baseline_root.resolve()) as b:
                for kind in kinds:
                    _, times = fetch_all(b, kinds[kind])
                    baseline[f"{kind}_sequential_ms"] = round(1000 * statistics.median(times), 2)
                    print(f"wrk: baseline API, {kind}, {args.duration_s} s ...", flush=True)
                    baseline[kind] = wrk_figures(b, files[kind], args)
        raw: dict[str, float] = {}
        for profile in ("false", "true"):
            kind = f"bbox_profile_{profile}"
            times = raw_sql_times(url, kinds[kind], profile == "true")
            raw[f"{kind}_ms"] = round(1000 * statistics.median(times), 3)
    for kind in kinds:
        a, b = api[kind], anchor[kind]
        result[kind] = {
            "api": a,
            "anchor": b,
            "anchor_rps_over_api_rps": round(b["requests_per_s"] / a["requests_per_s"], 2),
            "api_p99_over_anchor_p99": round(a["p99_ms"] / b["p99_ms"], 2),
        }
        if baseline:
            c = baseline[kind]
            result[kind]["baseline"] = c
            result[kind]["baseline_sequential_ms"] = baseline[f"{kind}_sequential_ms"]
            result[kind]["anchor_rps_over_baseline_rps"] = round(
                b["requests_per_s"] / c["requests_per_s"], 2
            )
            result[kind]["api_rps_over_baseline_rps"] = round(
                a["requests_per_s"] / c["requests_per_s"], 2
            )
    for profile in ("false", "true"):
        kind = f"bbox_profile_{profile}"
        seq = api[f"{kind}_sequential_ms"]
        result[kind]["sequential_handler_ms"] = seq
        result[kind]["raw_sql_ms"] = raw[f"{kind}_ms"]
        result[kind]["handler_over_raw_sql"] = round(seq / raw[f"{kind}_ms"], 2)
    result["segment"]["sequential_handler_ms"] = api["segment_sequential_ms"]
    path = write_result("read_ratios", result)
    print(json.dumps(result, indent=2))
    print(f"written to {path}")


if __name__ == "__main__":
    main()
