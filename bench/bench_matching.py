"""Map-matching throughput on the real Monaco network (a script, not a test).

Builds a long synthetic drive (random turns through the city), simulates a
1 Hz GNSS track with correlated (Gauss-Markov) and white error, a 1 % odometer scale error and a
200 Hz IMU timeline, then times `match_trip` on one core and prints GNSS fixes per second.

Run: ``./.venv/bin/python bench/bench_matching.py [--fixes 20000] [--repeat 3] [--profile]``
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time
from pathlib import Path

# One core: keep BLAS (used by the chain fit) from spreading over several threads.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from geo_helpers import random_walk, shared_data_dir, simulate_drive  # noqa: E402

from app.matching import match_trip  # noqa: E402
from app.matching.params import MatchParams  # noqa: E402
from app.roads import build_network, read_roads  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--fixes", type=int, default=20_000, help="length of the drive in 1 Hz fixes"
    )
    parser.add_argument("--repeat", type=int, default=3, help="timed runs (the best is reported)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--profile", action="store_true", help="print the top of a cProfile run")
    args = parser.parse_args()

    osm = shared_data_dir() / "osm-srtm-monaco" / "monaco.osm.gz"
    if not osm.exists():
        print(f"Monaco OSM file not found at {osm} (set ROADGRADE_SHARED_DATA)", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    network = build_network(read_roads(osm))
    network.tree  # noqa: B018  # build the lazy indexes outside the timed runs
    network.turn_graph  # noqa: B018
    print(f"network: {network} (built in {time.perf_counter() - t0:.2f} s)")

    # A random drive through the city (random turns, no U-turns except at dead ends); the
    # simulated mean speed is 10.5 m/s.
    items = random_walk(network, args.fixes * 10.5 * 1.02, args.seed)
    drive = simulate_drive(network, items, seed=args.seed)
    n_fix = drive.fix_t_s.size
    print(
        f"drive: {n_fix} fixes at 1 Hz, {drive.sample_t_s.size} IMU samples at 200 Hz, "
        f"{drive.true_route_m[-1] / 1000:.1f} km over {len(items)} segments"
    )

    params = MatchParams()

    def run():  # type: ignore[no-untyped-def]
        return match_trip(
            network,
            drive.fix_t_s,
            drive.fix_lon_deg,
            drive.fix_lat_deg,
            drive.sample_t_s,
            drive.odometer_m,
            params,
        )

    best = np.inf
    result = None
    for _ in range(args.repeat):
        t = time.perf_counter()
        result = run()
        best = min(best, time.perf_counter() - t)
    assert result is not None
    ok = (result.segment_index == drive.true_seg) & (result.direction == drive.true_dir)
    err = np.abs(result.distance_m - drive.true_dist_m)[ok]
    print(
        f"match_trip: best of {args.repeat}: {best:.3f} s -> {n_fix / best:,.0f} fixes/s "
        f"(pid {os.getpid()}, one core)"
    )
    print(
        f"quality: {ok.mean():.1%} of samples on the true segment and direction, "
        f"median distance error {np.median(err):.2f} m, {len(result.passes)} passes"
    )
    if args.profile:
        prof = cProfile.Profile()
        prof.enable()
        run()
        prof.disable()
        pstats.Stats(prof).sort_stats("cumulative").print_stats(25)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
