"""Does this checkout estimate exactly what another revision (main by default) estimates?

    ./.venv/bin/python bench/check_estimate_equal.py [--baseline-ref main] [--tol-deg 1e-6]

Both trees run the same inputs: `roadgrade estimate --roads --dem --individual` (fresh
processes) on the `hour` benchmark trip and on every trip of the `small` scenario (simulated
into out/bench/ once), and the per-trip stage in process, unrounded, on those trips with their
road network and DEM and in trip-only mode on the real drives of the shared data that the tests
use (Pune, Austin, comma2k19). The baseline is `git archive` of `--baseline-ref` (or the folder
`--baseline-root`) run with this virtualenv. Compared: every GeoJSON file (numbers within
`--tol-deg`, everything else equal) and every field of every `TripResult` (arrays within
`--tol-deg`, NaN where NaN; run times excluded). Exit status 1 on any difference.
"""

from __future__ import annotations

import argparse
import math
import os
import pickle
import subprocess
import sys
import tempfile
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
WORLDS = {"hour": ROOT / "out" / "bench" / "hour-s1", "small": ROOT / "out" / "bench" / "small-s1"}
CLI = "import sys; sys.path.insert(0, sys.argv.pop(1)); from app.cli import main; main()"


def _plain(obj: Any) -> Any:
    """Nested builtins and numpy arrays (what both trees can unpickle), run times left out."""
    import numpy as np

    if is_dataclass(obj) and not isinstance(obj, type):
        return {
            f.name: _plain(getattr(obj, f.name))
            for f in fields(obj)
            if f.name not in ("stage_seconds", "signals")
        }
    if isinstance(obj, np.ndarray):
        return np.array(obj)
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if obj is None or isinstance(obj, (str, int, float, bool)):
        return obj
    return repr(obj)


def dump(root: Path, out: Path) -> None:
    """Run in a fresh interpreter with `root` first on sys.path: every result into `out`."""
    sys.path.insert(0, str(root))
    sys.path.insert(1, str(ROOT / "tests"))
    from app.elevation import open_dem
    from app.estimation.params import EstimationParams
    from app.estimation.pipeline import DemSegmentCache, estimate_trip
    from app.importers import import_file
    from app.roads import build_network, read_roads
    from app.trips import load_trip, parse_trip

    params = EstimationParams()
    results: dict[str, Any] = {}
    for name, world in WORLDS.items():
        network = build_network(read_roads(world / "roads.geojson"))
        dem = open_dem(world / "dem.tif")
        cache = DemSegmentCache.for_params(dem, params)
        for path in sorted((world / "trips").glob("*.json.gz")):
            res = estimate_trip(load_trip(path), network, dem, params, dem_cache=cache)
            results[f"{name}/{path.name}"] = _plain(res)
    shared = Path(os.environ.get("ROADGRADE_SHARED_DATA", "/work/shared/data"))
    from test_real_drive_comma2k19 import comma_trip

    docs = {
        "pune": import_file(shared / "sensorlogger-android-pune").trip,
        "austin": import_file(shared / "sensorlog-iphonex-canbus-austin/dataset1_phone.csv").trip,
        "comma2k19": comma_trip(shared / "comma2k19-example/40")[0],
    }
    for name, doc in docs.items():
        results[f"real/{name}"] = _plain(estimate_trip(parse_trip(doc)))
    out.write_bytes(pickle.dumps(results))


def _compare(a: Any, b: Any, path: str, tol: float, diffs: list[str], worst: list[Any]) -> None:
    import numpy as np

    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or a.dtype.kind != b.dtype.kind:
            diffs.append(f"{path}: shape/dtype {a.shape} {a.dtype} vs {b.shape} {b.dtype}")
            return
        if a.dtype.kind in "fc":
            nan_a, nan_b = np.isnan(a), np.isnan(b)
            if (nan_a != nan_b).any():
                diffs.append(f"{path}: NaN at {int((nan_a != nan_b).sum())} other places")
                return
            d = float(np.max(np.abs(a[~nan_a] - b[~nan_b]), initial=0.0))
            if d > worst[0]:
                worst[:] = [d, f"{path} ({a.dtype})"]
            if d > tol:
                diffs.append(f"{path}: max |diff| {d:.3g}")
        elif not np.array_equal(a, b):
            diffs.append(f"{path}: {int((a != b).sum())} values differ")
        return
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            diffs.append(f"{path}: keys {sorted(set(a) ^ set(b))}")
        for k in a.keys() & b.keys():
            _compare(a[k], b[k], f"{path}.{k}", tol, diffs, worst)
        return
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            diffs.append(f"{path}: {len(a)} vs {len(b)} items")
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            _compare(x, y, f"{path}[{i}]", tol, diffs, worst)
        return
    if isinstance(a, float) and isinstance(b, (int, float)) and not isinstance(b, bool):
        if math.isnan(a) and math.isnan(float(b)):
            return
        d = abs(a - float(b))
        if d > worst[0]:
            worst[:] = [d, path]
        if not d <= tol:
            diffs.append(f"{path}: {a!r} vs {b!r}")
        return
    if a != b:
        diffs.append(f"{path}: {a!r} vs {b!r}")


def run_tree(root: Path, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(root)}
    for name, world in WORLDS.items():
        trips = sorted(str(p) for p in (world / "trips").glob("*.json.gz"))
        cmd = [py, "-c", CLI, str(root), "estimate", "--roads", str(world / "roads.geojson")]
        cmd += ["--dem", str(world / "dem.tif"), "--out", str(out / f"{name}.geojson")]
        cmd += ["--individual", str(out / f"{name}-individual"), *trips]
        subprocess.run(cmd, check=True, capture_output=True, env=env, cwd=ROOT)
        cmd = [
            py,
            "-c",
            CLI,
            str(root),
            "estimate",
            "--out",
            str(out / f"{name}-trip-only.geojson"),
        ]
        subprocess.run([*cmd, trips[0]], check=True, capture_output=True, env=env, cwd=ROOT)
    subprocess.run(
        [py, __file__, "--dump", str(root), str(out / "results.pickle")],
        check=True,
        env=env,
        cwd=ROOT,
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--baseline-ref", default="main")
    ap.add_argument("--baseline-root", type=Path)
    ap.add_argument("--tol-deg", type=float, default=1e-6)
    ap.add_argument("--dump", nargs=2, metavar=("ROOT", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.dump:
        dump(Path(args.dump[0]), Path(args.dump[1]))
        return 0
    import orjson

    for name, world in WORLDS.items():
        if not (world / "truth.json").exists():
            simulate = ["simulate", "--scenario", name, "--seed", "1", "--out", str(world)]
            subprocess.run([sys.executable, "-m", "app", *simulate], check=True, cwd=ROOT)
    with tempfile.TemporaryDirectory() as tmp:
        base = args.baseline_root
        if base is None:
            base = Path(tmp) / "baseline"
            base.mkdir()
            archive = subprocess.run(
                ["git", "archive", args.baseline_ref], check=True, capture_output=True, cwd=ROOT
            ).stdout
            subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
        outs = {"baseline": Path(tmp) / "out-baseline", "this": Path(tmp) / "out-this"}
        run_tree(base, outs["baseline"])
        run_tree(ROOT, outs["this"])
        diffs: list[str] = []
        worst: list[Any] = [0.0, ""]
        files = sorted(p.relative_to(outs["baseline"]) for p in outs["baseline"].rglob("*.geojson"))
        mine = sorted(p.relative_to(outs["this"]) for p in outs["this"].rglob("*.geojson"))
        if files != mine:
            diffs.append(f"files differ: {sorted(set(files) ^ set(mine))}")
        for rel in files:
            if (outs["this"] / rel).exists():
                a = orjson.loads((outs["baseline"] / rel).read_bytes())
                b = orjson.loads((outs["this"] / rel).read_bytes())
                _compare(a, b, str(rel), args.tol_deg, diffs, worst)
        a = pickle.loads((outs["baseline"] / "results.pickle").read_bytes())
        b = pickle.loads((outs["this"] / "results.pickle").read_bytes())
        _compare(a, b, "results", args.tol_deg, diffs, worst)
    print(
        f"{len(files)} GeoJSON files and {len(a)} trip results compared "
        f"({', '.join(sorted(a))}); largest |difference| {worst[0]:.3g} {worst[1]}"
    )
    for line in diffs[:50]:
        print("DIFF", line)
    print("identical within tolerance" if not diffs else f"{len(diffs)} differences")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
