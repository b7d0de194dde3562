"""Give the baselines their best settings, on tuning seeds only (never the report's seeds).

For 3RD the complementary filter's cut-off, for the DEM baseline the Eq. 6 distance D, are
swept on the `paper` scenario's tuning seeds; the best AE90 wins and is what
app/evaluation/baselines.py uses. Run: ./.venv/bin/python bench/tune_baselines.py --seeds 1,2,3
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.estimation.params import EstimationParams
from app.evaluation.experiment import dem_errors, process_all, third_errors, world_from_simulation
from app.evaluation.metrics import ErrorSample

CUTOFFS_HZ = (0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5)
WINDOWS_M = (30.0, 60.0, 100.0, 150.0, 200.0, 300.0, 450.0, 600.0)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--scenario", default="paper")
    args = ap.parse_args()
    params = EstimationParams()
    third: dict[float, ErrorSample] = {c: ErrorSample() for c in CUTOFFS_HZ}
    dem: dict[float, ErrorSample] = {w: ErrorSample() for w in WINDOWS_M}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in (int(s) for s in args.seeds.split(",")):
            world = world_from_simulation(args.scenario, seed, Path(tmp), with_bad_source=False)
            proc = process_all(world, world.trips, params, keep=True, progress=None)
            segs = sorted({p.segment_id for r in proc.results for p in r.passes})
            for c in CUTOFFS_HZ:
                third[c].merge(third_errors(world, proc, c)[0])
            for w in WINDOWS_M:
                dem[w].merge(dem_errors(world, segs, w)[0])
            print(f"seed {seed} done", flush=True)
    print("\n3RD cut-off (Hz): AE50 / AE90 (deg)")
    for c, e in third.items():
        s = e.summary()
        print(f"  {c:6.3f}  {s['ae50_deg']:.3f} / {s['ae90_deg']:.3f}")
    best_c = min(third, key=lambda c: third[c].summary()["ae90_deg"] or np.inf)
    print(f"best 3RD cut-off: {best_c} Hz")
    print("\nDEM Eq. 6 distance D (m): AE50 / AE90 (deg)")
    for w, e in dem.items():
        s = e.summary()
        print(f"  {w:6.0f}  {s['ae50_deg']:.3f} / {s['ae90_deg']:.3f}")
    best_w = min(dem, key=lambda w: dem[w].summary()["ae90_deg"] or np.inf)
    print(f"best DEM distance: {best_w} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
