"""Benchmark: the per-trip pipeline on one hour of 200 Hz driving, against the time needed
only to load that trip file into numpy arrays. Also CRH over 100 trips x 5,000 bins.

Run: ./.venv/bin/python bench/bench_pipeline.py [--repeat 5] [--out out/bench]
    [--filters compiled|estimate|lapack] [--param group.name=value ...] [--vs-param ...]
`--param`: the pipeline's parameters (defaults otherwise); `--vs-param`: a second parameter set
timed in turns with the first, e.g. `--vs-param preprocess.estimation_rate_hz=200`.
`--filters`: the filters' recursions as a worker runs them (`compiled`, scipy.signal, the
default), as `roadgrade estimate` does (`estimate`: scipy.signal's second-order-section loop
loaded without its package, app/estimation/filters.py) or in LAPACK only (`lapack`, where that
loop cannot be loaded).
Pins itself to one core (os.sched_setaffinity) and one BLAS thread; prints medians.
"""

from __future__ import annotations

import argparse
import gzip
import os
import statistics
import sys
import time
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402
import orjson  # noqa: E402


def raw_load(path: Path) -> dict[str, np.ndarray]:
    """Only load: read, gunzip, parse JSON, turn every array into a numpy array."""
    doc = orjson.loads(gzip.decompress(path.read_bytes()))
    out = {}
    for name, stream in doc["streams"].items():
        for key, values in stream.items():
            out[f"{name}.{key}"] = np.asarray(values, dtype=np.float64)
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path("out/bench"))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--filters", choices=("compiled", "estimate", "lapack"), default="compiled")
    ap.add_argument(
        "--param", action="append", default=[], help="group.name=value for the pipeline"
    )
    ap.add_argument(
        "--vs-param",
        action="append",
        default=None,
        help="group.name=value of a second parameter set, timed in turns with the first",
    )
    args = ap.parse_args()
    from app.estimation import filters

    if args.filters == "compiled":
        filters.use_compiled_filters()
    elif args.filters == "lapack":
        filters._kernel = False  # as where scipy's loop cannot be loaded
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from app.aggregation import discover_truth
    from app.elevation import open_dem
    from app.estimation.config import load_params
    from app.estimation.pipeline import DemSegmentCache, estimate_trip
    from app.roads import build_network, read_roads
    from app.simulation.fleet import generate, write_world
    from app.trips import load_trip

    world = args.out / f"hour-s{args.seed}"
    if not (world / "truth.json").exists():
        print(f"simulating the benchmark trip into {world} ...", flush=True)
        write_world(generate("hour", args.seed), world)
    trip_path = sorted((world / "trips").glob("*.json.gz"))[0]
    network = build_network(read_roads(world / "roads.geojson"))
    dem = open_dem(world / "dem.tif")
    params = load_params(None, args.param)
    vs = None if args.vs_param is None else load_params(None, args.vs_param)
    trip = load_trip(trip_path)
    minutes = trip.duration_s / 60.0
    print(
        f"trip: {trip_path.name}, {minutes:.1f} min, {len(trip.accelerometer)} accelerometer + "
        f"{len(trip.gyroscope)} gyroscope samples at {trip.accelerometer.rate_hz:.0f} Hz, "
        f"{len(trip.gps)} GNSS fixes, {trip_path.stat().st_size / 1e6:.1f} MB gzip"
    )
    # warm-up (imports, caches)
    estimate_trip(trip, network, dem, params)
    if vs is not None:
        estimate_trip(trip, network, dem, vs)
    raw, full_load, proc, proc_vs = [], [], [], []
    stages: dict[str, list[float]] = {}
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        raw_load(trip_path)
        t1 = time.perf_counter()
        tr = load_trip(trip_path)
        t2 = time.perf_counter()
        cache = DemSegmentCache.for_params(dem, params)
        res = estimate_trip(tr, network, dem, params, dem_cache=cache)
        t3 = time.perf_counter()
        assert res.status == "processed", res.reason
        raw.append(t1 - t0)
        full_load.append(t2 - t1)
        proc.append(t3 - t2)
        for k, v in res.stage_seconds.items():
            stages.setdefault(k, []).append(v)
        if vs is not None:
            t4 = time.perf_counter()
            estimate_trip(tr, network, dem, vs, dem_cache=DemSegmentCache.for_params(dem, vs))
            proc_vs.append(time.perf_counter() - t4)
    med = statistics.median
    scale = 60.0 / minutes  # per hour of driving
    print(
        f"\nmedians over {args.repeat} runs, one core, scaled to one hour of driving "
        f"({args.filters} filters):"
    )
    print(f"  load only (gunzip + JSON + numpy): {med(raw) * scale:.3f} s")
    print(f"  load + validate (load_trip):       {med(full_load) * scale:.3f} s")
    print(f"  per-trip pipeline (estimate_trip):  {med(proc) * scale:.3f} s")
    print(f"  load + pipeline / load only:       {(med(full_load) + med(proc)) / med(raw):.2f}x")
    print(f"  pipeline / load only:              {med(proc) / med(raw):.2f}x")
    print(
        "  stages (s per hour):", ", ".join(f"{k} {med(v) * scale:.3f}" for k, v in stages.items())
    )
    if proc_vs:
        print(
            f"  pipeline with {' '.join(args.vs_param)} (in turns): {med(proc_vs) * scale:.3f} s; "
            f"this / that {med(proc) / med(proc_vs):.2f}"
        )
    # CRH over 100 trips x 5,000 bins
    rng = np.random.default_rng(0)
    truth = rng.normal(0, 2, 5000)
    c = truth + rng.normal(0, 0.3, (100, 5000)) * rng.uniform(0.5, 3, 100)[:, None]
    c[rng.uniform(size=c.shape) < 0.2] = np.nan
    discover_truth(c, "crh")
    times = []
    for _ in range(max(args.repeat, 5)):
        t = time.perf_counter()
        discover_truth(c, "crh")
        times.append(time.perf_counter() - t)
    print(
        f"\nCRH, 100 sources x 5,000 bins: median {med(times) * 1000:.1f} ms "
        f"(min {min(times) * 1000:.1f} ms)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
