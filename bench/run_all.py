"""`make bench`: every benchmark of the project, one after the other, with their figures.

- bench/bench_pipeline.py  per-trip pipeline on an hour of 200 Hz driving vs loading it; CRH
- bench/bench_matching.py  map matching throughput (GNSS fixes per second)
- bench/bench_service.py   uploads, read latency, aggregation (SQLite and PostGIS)
- bench/bench_maps.py      ogr2ogr from the OGC API, z14/z8 tiles, the map page's first tile
Load and scale runs of the hardened service live in bench/load/ (see docs/scaling.md).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHES = ["bench_pipeline.py", "bench_matching.py", "bench_service.py", "bench_maps.py"]


def main() -> int:
    failed = []
    for name in BENCHES:
        path = HERE / name
        if not path.exists():
            continue
        print(f"\n===== {name} =====", flush=True)
        rc = subprocess.call([sys.executable, str(path)])
        if rc:
            failed.append(name)
    if failed:
        print(f"\nfailed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
