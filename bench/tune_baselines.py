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
    print_best("3RD cut-off (Hz)", third, "6.3f", "3RD cut-off", "Hz")
    print_best("DEM Eq. 6 distance D (m)", dem, "6.0f", "DEM distance", "m")
    return 0


def print_best(
    title: str, errors: dict[float, ErrorSample], key_format: str, best: str, unit: str
) -> None:
    """AE50 / AE90 of each candidate value, then the value of the lowest AE90."""
    print(f"\n{title}: AE50 / AE90 (deg)")
    for key, e in errors.items():
        s = e.summary()
        print(f"  {key:{key_format}}  {s['ae50_deg']:.3f} / {s['ae90_deg']:.3f}")
    chosen = min(errors, key=lambda k: errors[k].summary()["ae90_deg"] or np.inf)
    print(f"best {best}: {chosen} {unit}")


if __name__ == "__main__":
    raise SystemExit(main())
