"""`roadgrade estimate` as a whole process, as a ratio to a process that only loads the same
trip file into numpy arrays (read, gunzip, orjson, np.asarray per array), in the same run;
also against load-only processes that load as `roadgrade estimate` does: with ISA-L's gunzip,
and with ISA-L and the big arrays read straight into numpy (`app.trips.document`, simdjson).

    ./.venv/bin/python bench/load/cli_ratio.py [--scenario hour] [--seed 1] [--repeat 3]

The trip is the longest of the scenario's simulated fleet (`hour`: one hour at 200 Hz, written
to out/bench/ once, as bench/bench_pipeline.py does). Each process is started fresh; medians of
`--repeat` runs, wall and CPU time (the CPU of `roadgrade estimate` includes its trip reader
process, which parses on the second core); then `--repeat` pairs of `roadgrade estimate` and the
load-only process started in turns, the median (min, max) of their per-pair ratios, which
holds when the machine's speed drifts between the blocks of runs. Also `roadgrade --help` and
`roadgrade estimate --help`. Results: out/load/cli_ratio.json.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from common import OUT, ROOT, write_result  # noqa: E402

LOAD_ONLY = """
import gzip, sys
import numpy as np, orjson
doc = orjson.loads(gzip.decompress(open(sys.argv[1], "rb").read()))
arrays = [np.asarray(v, dtype=np.float64) for s in doc["streams"].values() for v in s.values()]
"""
# the same with ISA-L's inflate, as `roadgrade estimate` decompresses (app/trips/inflate.py)
LOAD_ONLY_ISAL = LOAD_ONLY.replace("import gzip, sys", "import sys; from isal import igzip as gzip")
# ... and the big arrays straight into numpy, the rest of the document as orjson has it
LOAD_ONLY_FAST = """
import sys
import numpy as np
from isal import igzip
from app.trips.document import NumberArray, loads_document
doc = loads_document(igzip.decompress(open(sys.argv[1], "rb").read()))
arrays = [
    v.values if isinstance(v, NumberArray) else np.asarray(v, dtype=np.float64)
    for s in doc["streams"].values()
    for v in s.values()
]
"""
ROADGRADE = str(Path(sys.executable).with_name("roadgrade"))


def timed(cmd: list[str], repeat: int) -> tuple[float, float]:
    """Medians over `repeat` fresh processes of (wall s, CPU s: user + system of the process
    and every process it waited for, e.g. `roadgrade estimate`'s trip reader)."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    walls, cpus = [], []
    for _ in range(repeat):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, env=env, cwd=ROOT)
        walls.append(time.perf_counter() - t)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return statistics.median(walls), statistics.median(cpus)


def wall_s(cmd: list[str], repeat: int) -> float:
    return timed(cmd, repeat)[0]


def paired_ratio(cmd_a: list[str], cmd_b: list[str], pairs: int) -> tuple[float, float, float]:
    """A and B started in turns (A B A B ...), `pairs` times: the median, min and max of the
    per-pair wall-time ratios A / B (a pair shares the machine's speed of the moment)."""
    ratios = [timed(cmd_a, 1)[0] / timed(cmd_b, 1)[0] for _ in range(pairs)]
    return statistics.median(ratios), min(ratios), max(ratios)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenario", default="hour")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    world = ROOT / "out" / "bench" / f"{args.scenario}-s{args.seed}"
    if not (world / "truth.json").exists():
        print(f"simulating the '{args.scenario}' world into {world} ...", flush=True)
        subprocess.run(
            [
                ROADGRADE,
                "simulate",
                "--scenario",
                args.scenario,
                "--seed",
                str(args.seed),
                "--out",
                str(world),
            ],
            check=True,
        )
    trip = max((world / "trips").glob("*.json.gz"), key=lambda p: p.stat().st_size)
    out = OUT / "cli_ratio.geojson"
    OUT.mkdir(parents=True, exist_ok=True)
    estimate = [
        ROADGRADE,
        "estimate",
        "--roads",
        str(world / "roads.geojson"),
        "--dem",
        str(world / "dem.tif"),
        "--out",
        str(out),
        str(trip),
    ]
    load_s, load_cpu_s = timed([sys.executable, "-c", LOAD_ONLY, str(trip)], args.repeat)
    estimate_s, estimate_cpu_s = timed(estimate, args.repeat)
    load_isal_s, _ = timed([sys.executable, "-c", LOAD_ONLY_ISAL, str(trip)], args.repeat)
    load_fast_s, _ = timed([sys.executable, "-c", LOAD_ONLY_FAST, str(trip)], args.repeat)
    paired, paired_lo, paired_hi = paired_ratio(
        estimate, [sys.executable, "-c", LOAD_ONLY, str(trip)], args.repeat
    )
    help_s = wall_s([ROADGRADE, "--help"], args.repeat)
    estimate_help_s = wall_s([ROADGRADE, "estimate", "--help"], args.repeat)
    result = {
        "trip": trip.name,
        "trip_mb_gzip": round(trip.stat().st_size / 1e6, 2),
        "load_only_s": round(load_s, 2),
        "estimate_s": round(estimate_s, 2),
        "estimate_over_load_only": round(estimate_s / load_s, 2),
        "estimate_over_load_only_paired": [
            round(paired, 2),
            round(paired_lo, 2),
            round(paired_hi, 2),
        ],
        "load_only_isal_s": round(load_isal_s, 2),
        "estimate_over_load_only_isal": round(estimate_s / load_isal_s, 2),
        "load_only_isal_simdjson_s": round(load_fast_s, 2),
        "estimate_over_load_only_isal_simdjson": round(estimate_s / load_fast_s, 2),
        "load_only_cpu_s": round(load_cpu_s, 2),
        "estimate_cpu_s": round(estimate_cpu_s, 2),
        "estimate_over_load_only_cpu": round(estimate_cpu_s / load_cpu_s, 2),
        "help_s": round(help_s, 2),
        "estimate_help_s": round(estimate_help_s, 2),
        "command": " ".join(estimate),
    }
    path = write_result("cli_ratio", result)
    print(json.dumps(result, indent=2))
    print(f"written to {path}")


if __name__ == "__main__":
    main()
