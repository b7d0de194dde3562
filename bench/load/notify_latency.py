"""How long after a writer's COMMIT returns the read memo's listener hears of it.

    ./.venv/bin/python bench/load/notify_latency.py [--writes 500]

On a fresh migrated PostGIS database (one published segment), one asyncpg connection LISTENs
on the read memo's channel (app.store.async_reads.CHANNEL) as the API's listener does, another
rewrites the segment's cached feature `--writes` times, one statement per transaction; for each
write the time from its COMMIT returning to the notification's callback running on the same
event loop. This is the window in which an API process's memo can still serve the previous
answer (docs/service.md). Results: out/load/notify_latency.json.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import orjson

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from common import postgis_database, write_result  # noqa: E402

from app.processing.roads import import_roads  # noqa: E402
from app.store import Database  # noqa: E402
from app.store.async_reads import CHANNEL, asyncpg_dsn  # noqa: E402


def _grid() -> bytes:
    line = {"type": "LineString", "coordinates": [[7.40, 43.70], [7.401, 43.70]]}
    feature = {"type": "Feature", "properties": {"id": "r"}, "geometry": line}
    return orjson.dumps({"type": "FeatureCollection", "features": [feature]})


async def measure(dsn: str, writes: int) -> list[float]:
    import asyncpg

    listener, writer = await asyncpg.connect(dsn), await asyncpg.connect(dsn)
    heard: asyncio.Queue[float] = asyncio.Queue()
    await listener.add_listener(CHANNEL, lambda *_: heard.put_nowait(time.perf_counter()))
    segment_id = await writer.fetchval("SELECT segment_id FROM segments LIMIT 1")
    after_ms = []
    for _ in range(writes):
        await writer.execute(
            "UPDATE segments SET updated_at = now() WHERE segment_id = $1", segment_id
        )
        committed = time.perf_counter()
        after_ms.append(1000 * (await heard.get() - committed))
    await listener.close()
    await writer.close()
    return after_ms


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--writes", type=int, default=500)
    args = ap.parse_args()
    with postgis_database("notify") as url:
        db = Database(url)
        import_roads(db, _grid(), "application/geo+json")
        db.dispose()
        after_ms = np.asarray(asyncio.run(measure(asyncpg_dsn(url), args.writes)))
    result: dict[str, Any] = {
        "writes": args.writes,
        # negative: the callback ran before the writer's coroutine resumed
        **{f"p{q}_ms": round(float(np.percentile(after_ms, q)), 3) for q in (50, 90, 99)},
        "max_ms": round(float(after_ms.max()), 3),
    }
    path = write_result("notify_latency", result)
    print(orjson.dumps(result, option=orjson.OPT_INDENT_2).decode())
    print(f"written to {path}")


if __name__ == "__main__":
    main()
