"""The base figures of `roadgrade evaluate` without its sweeps, for before/after comparisons.

Indiv-Prof, Agg-Prof-Final and the trip-only profiles (all height sources, with the DEM, or
without it with `--no-dem`: barometer and GNSS altitude), and
their split by situation, every metre of every seed pooled (`ErrorSample.merge`), from the
evaluation's own functions (`app.evaluation.experiment`). About 30 s per `situations` seed,
1-1.5 min per `paper`, `hard` or `crowd` seed on one core.

    ./.venv/bin/python bench/eval_base_figures.py situations 21,22,23 out/base.json \\
        drift.max_knot_s=0
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from app.estimation.config import load_params
from app.evaluation import experiment as ex
from app.evaluation.metrics import ErrorSample


def main(argv: list[str]) -> None:
    with_dem = "--no-dem" not in argv
    argv = [a for a in argv if a != "--no-dem"]
    scenario, seeds_text, out = argv[0], argv[1], argv[2]
    seeds = [int(s) for s in seeds_text.split(",")]
    params = load_params(None, argv[3:])
    pooled: dict[str, ErrorSample] = {}
    per_seed: dict[int, dict[str, Any]] = {}
    start = time.time()
    for seed in seeds:
        with tempfile.TemporaryDirectory() as tmp:
            world = ex.world_from_simulation(scenario, seed, Path(tmp), with_bad_source=False)
            base = ex.process_all(
                world, world.trips, params, keep=True, progress=None, with_dem=with_dem
            )
            ok = [r for r in base.results if r.status == "processed"]
            parts = {"Indiv-Prof": ex.indiv_errors(world, ok)}
            agg = ex.aggregate_errors(world, ok, params)
            parts["Agg-Prof-Final"] = agg.profile
            for k, v in ex.trip_only_errors(world, ok, base.signals).items():
                parts[f"trip-only {k}"] = v
            for method, by in ex.pass_situation_errors(world, ok, agg).items():
                for k, v in by.items():
                    parts[f"{method} {k}"] = v
            for k, v in parts.items():
                pooled.setdefault(k, ErrorSample()).merge(v)
            per_seed[seed] = {k: parts[k].summary() for k in ("Indiv-Prof", "Agg-Prof-Final")}
    res = {
        "scenario": scenario,
        "seeds": seeds,
        "params": argv[3:],
        "dem": with_dem,
        "seconds": round(time.time() - start),
        "pooled": {k: v.summary() for k, v in pooled.items()},
        "per_seed": per_seed,
    }
    Path(out).write_text(json.dumps(res, indent=1))
    print(scenario, seeds, argv[3:], "" if with_dem else "no DEM", f"{res['seconds']} s")
    for k, v in res["pooled"].items():
        if v["ae50_deg"] is not None:
            print(f"  {k:40s} {v['ae50_deg']:.3f} / {v['ae90_deg']:.3f}  {v['evaluated_m']:.0f} m")


if __name__ == "__main__":
    main(sys.argv[1:])
