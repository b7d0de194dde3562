"""Aggregation fanned out: one operator job over N dirty segments with one Celery worker
process, then with two, in the same run, on PostGIS and Redis.

    ./.venv/bin/python bench/load/aggregation_workers.py [--segments 1000] [--passes 2]
        [--chunk 50] [--workers 1,2]

Seeds N segments with `--passes` synthetic processed passes each (bench/load/aggregation.py),
then for each worker count (in the order given; repeat counts, e.g. `--workers 1,2,2,1`, to
see the order's effect: medians per count): the estimates deleted, that many
`celery worker --concurrency=1` processes started, one aggregation job requested (split into
chunks of `--chunk` segments,
ROADGRADE_AGGREGATION_CHUNK_SEGMENTS) and timed from the request until the job succeeded.
Reports the time with two workers as a ratio to one, and checks that every run stored the same
estimates. Results: out/load/aggregation_workers.json.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import redis
import sqlalchemy as sa

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from aggregation import add_trip, network, store_network, truths_for  # noqa: E402
from common import OUT, REDIS_DEFAULT, ROOT, postgis_database, write_result  # noqa: E402

from app.processing import aggregation  # noqa: E402
from app.processing.queue import CeleryTaskQueue  # noqa: E402
from app.store import Database  # noqa: E402
from app.store.models import AggregationJobRow, SegmentEstimateRow  # noqa: E402
from workers.launch import worker_command  # noqa: E402


def start_workers(n: int, env: dict[str, str]) -> list[subprocess.Popen[bytes]]:
    procs = []
    logs = []
    for i in range(n):
        log = OUT / f"celery-agg-{n}-{i}.log"
        logs.append(log)
        procs.append(
            subprocess.Popen(
                worker_command(f"agg{i}"),
                cwd=ROOT,
                env=env,
                stdout=log.open("wb"),
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        )
    deadline = time.monotonic() + 120
    while not all("ready." in log.read_text(errors="replace") for log in logs):
        if time.monotonic() > deadline:
            stop_workers(procs)
            raise RuntimeError("celery workers did not start; see out/load/celery-agg-*.log")
        time.sleep(0.2)
    return procs


def stop_workers(procs: list[subprocess.Popen[bytes]]) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)


def estimates(db: Database) -> dict[str, tuple[Any, ...]]:
    cols = [c for c in SegmentEstimateRow.__table__.c if c.name != "updated_at"]
    with db.unit_of_work(write=False) as s:
        return {row[0]: tuple(row) for row in s.execute(sa.select(*cols))}


def timed_job(db: Database, redis_url: str, timeout_s: float) -> tuple[float, tuple[Any, ...]]:
    queue = CeleryTaskQueue(redis_url, visibility_timeout_s=3600)
    t0 = time.perf_counter()
    job_id = aggregation.request_job(db, queue, None).job_id
    deadline = time.monotonic() + timeout_s
    while True:
        with db.unit_of_work(write=False) as s:
            job = s.get(AggregationJobRow, job_id)
            assert job is not None
            state = (job.status, job.n_segments, job.n_done, job.n_updated)
        if state[0] in ("succeeded", "failed"):
            break
        if time.monotonic() > deadline:
            raise RuntimeError(f"job not finished in {timeout_s} s: {state}")
        time.sleep(0.05)
    queue.stop()
    return time.perf_counter() - t0, state


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--segments", type=int, default=1000)
    ap.add_argument("--passes", type=int, default=2)
    ap.add_argument("--chunk", type=int, default=50)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--redis-url", default=REDIS_DEFAULT)
    args = ap.parse_args()
    counts = [int(x) for x in args.workers.split(",")]
    OUT.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {"segments": args.segments, "passes": args.passes, "chunk": args.chunk}
    with postgis_database("aggworkers") as url:
        db = Database(url)
        segs = network(args.segments)
        store_network(db, segs)
        rng = np.random.default_rng(3)
        truths = truths_for(segs, rng)
        for k in range(args.passes):
            add_trip(db, f"bench-trip-{k}", segs, truths, rng)
        # the planner's statistics of the freshly written tables, as autovacuum would have
        # them on a running server (without, the first run's plans differ from the next's)
        with db.engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
            conn.execute(sa.text("VACUUM ANALYZE"))
        env = {k: v for k, v in os.environ.items() if not k.startswith("ROADGRADE_")}
        env.update(
            ROADGRADE_DATABASE_URL=url,
            ROADGRADE_REDIS_URL=args.redis_url,
            ROADGRADE_AGGREGATION_CHUNK_SEGMENTS=str(args.chunk),
            ROADGRADE_AGGREGATION_INTERVAL_S="3600",  # no periodic run during the timing
            PYTHONPATH=str(ROOT),
        )
        runs: dict[int, list[dict[str, Any]]] = {}
        reference: dict[str, Any] | None = None
        for n in counts:
            redis.Redis.from_url(args.redis_url).flushdb()
            with db.unit_of_work() as s:
                s.execute(sa.delete(SegmentEstimateRow))
            procs = start_workers(n, env)
            try:
                print(f"aggregation job, {n} worker(s) ...", flush=True)
                seconds, state = timed_job(db, args.redis_url, timeout_s=1800)
            finally:
                stop_workers(procs)
            got = estimates(db)
            same = reference is None or got == reference
            reference = reference or got
            run = {
                "seconds": round(seconds, 2),
                "segments_per_s": round(args.segments / seconds, 1),
                "job": state,
                "same_estimates_as_first_run": same,
            }
            runs.setdefault(n, []).append(run)
            print(json.dumps(run), flush=True)
        db.dispose()
    result["runs"] = runs
    result["median_s"] = {n: statistics.median(r["seconds"] for r in rs) for n, rs in runs.items()}
    if 1 in runs and 2 in runs:
        ratio = result["median_s"][1] / result["median_s"][2]
        result["one_worker_over_two_workers"] = round(ratio, 2)
    path = write_result("aggregation_workers", result)
    print(json.dumps(result, indent=2))
    print(f"written to {path}")


if __name__ == "__main__":
    main()
