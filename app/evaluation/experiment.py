"""Run the paper's evaluation on one world: every variant of Fig. 11-17 and Table 1, plus
GTM/CATD, a bad source and GPS-only speed. Numbers only; `app.evaluation.report` draws them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from app.aggregation.segment import aggregate_segment_with_stages
from app.elevation import Dem, grade_from_elevation, open_dem
from app.estimation.grid import profile_points
from app.estimation.offset import high_similarity_regions, paper_offset
from app.estimation.params import AggregationMethod, EstimationParams
from app.estimation.passes import DemSegmentCache, indiv_profile
from app.estimation.pipeline import estimate_trip
from app.estimation.products import PassProduct, TripResult
from app.evaluation.baselines import DEM_BASELINE_WINDOW_M, DEM_SMOOTH_WINDOW_M, third_pitch_deg
from app.evaluation.metrics import ErrorSample
from app.roads import RoadNetwork, build_network, read_roads, roads_from_geojson
from app.simulation.truth import Truth, load_truth
from app.trips import Trip, load_trip, parse_trip

TABLE1_SETTINGS: tuple[tuple[float, float], ...] = (
    (0.5, 0.1),
    (0.7, 0.15),
    (0.9, 0.2),
    (1.3, 0.3),
    (2.0, 0.5),
)
TRIP_COUNTS: tuple[int, ...] = (1, 2, 4, 8, 15)

Progress = Callable[[str], None]


@dataclass
class World:
    """A world to evaluate: network, DEM, truth and its trips (in memory)."""

    name: str
    network: RoadNetwork
    dem: Dem
    truth: Truth
    trips: list[Trip]
    bad_source_trips: list[Trip] | None = None  # the same fleet with one loose phone holder
    meta: dict[str, Any] = field(default_factory=dict)
    # per trip id, the simulator's per-sample truth: t_s, road_grade_deg, situation (codes)
    series: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)


def world_from_simulation(
    scenario: str, seed: int, work_dir: Path, with_bad_source: bool = True
) -> World:
    from app.simulation import get_scenario
    from app.simulation.fleet import generate, write_world

    sc = get_scenario(scenario)
    sim = generate(sc, seed)
    out = work_dir / f"{scenario}-s{seed}"
    write_world(sim, out)
    trips = [parse_trip(t.doc) for t in sim.trips]
    bad = None
    if with_bad_source and sc.fleet.loose_mount_trips == 0:
        bad_sc = replace(sc, fleet=replace(sc.fleet, loose_mount_trips=1))
        bad_sim = generate(bad_sc, seed)
        bad = [parse_trip(t.doc) for t in bad_sim.trips]
    network = build_network(roads_from_geojson(sim.roads_geojson))
    return World(
        f"{scenario} seed {seed}",
        network,
        open_dem(out / "dem.tif"),
        sim.truth,
        trips,
        bad,
        {"scenario": scenario, "seed": seed, "truth_trips": sim.truth.meta.get("trips", [])},
        {
            t.trip_id: {k: t.series[k] for k in ("t_s", "road_grade_deg", "situation")}
            for t in sim.trips
        },
    )


def world_from_dir(path: Path) -> World:
    """A world and fleet on disk: roads.geojson (or .osm/.pbf), dem.tif, trips/, truth.json."""
    roads = next(
        (path / n for n in ("roads.geojson", "roads.osm.pbf", "roads.osm") if (path / n).exists()),
        None,
    )
    if roads is None:
        raise ValueError(f"{path}: no roads.geojson (or roads.osm[.pbf])")
    dem_path = next((path / n for n in ("dem.tif", "dem") if (path / n).exists()), None)
    if dem_path is None:
        raise ValueError(f"{path}: no dem.tif")
    if not (path / "truth.json").exists():
        raise ValueError(f"{path}: no truth.json (an evaluation needs the true grade)")
    files = sorted((path / "trips").glob("*.json*"))
    if not files:
        raise ValueError(f"{path}/trips: no trip files")
    return World(
        path.name,
        build_network(read_roads(roads)),
        open_dem(dem_path),
        load_truth(path / "truth.json"),
        [load_trip(f) for f in files],
        None,
        {"data": str(path)},
    )


@dataclass
class Processed:
    results: list[TripResult]
    signals: dict[str, Any]  # trip_id -> TripSignals (only when kept)


def process_all(
    world: World,
    trips: Sequence[Trip],
    params: EstimationParams,
    keep: bool,
    progress: Progress | None,
    with_dem: bool = True,
) -> Processed:
    """Run the per-trip stage on `trips`. with_dem=False hides the DEM from the offset (the
    passes keep the DEM grade of their segments for diagnostics)."""
    cache = DemSegmentCache.for_params(world.dem, params)
    results, signals = [], {}
    for trip in trips:
        r = estimate_trip(
            trip,
            world.network,
            world.dem if with_dem else None,
            params,
            dem_cache=cache,
            keep_signals=keep,
        )
        if keep and r.signals is not None:
            signals[r.trip_id] = r.signals
            r.signals = None
        results.append(r)
        if progress:
            progress(trip.trip_id)
    return Processed(results, signals)


# ---------------------------------------------------------------------------------------------
# error collection


def _truth_points(world: World, seg_id: str, x_m: np.ndarray) -> np.ndarray:
    seg = world.network.segment(seg_id)
    return world.truth.segment_grade(seg.road_id, seg.coords_lonlat, x_m)


def _pass_row(p: PassProduct, values: np.ndarray, step: float, length_m: float) -> np.ndarray:
    n = int(np.ceil(length_m / step))
    row = np.full(n, np.nan)
    hi = min(p.profile_i0 + values.size, n)
    row[p.profile_i0 : hi] = values[: hi - p.profile_i0]
    return row


def indiv_errors(
    world: World, results: Sequence[TripResult], attr: str = "indiv_deg"
) -> ErrorSample:
    err = ErrorSample()
    for r in results:
        for p in r.passes:
            seg = world.network.segment(p.segment_id)
            row = _pass_row(p, getattr(p, attr).astype(float), p.profile_step_m, seg.length_m)
            pts = profile_points(row, p.profile_step_m, 1.0, seg.length_m)
            err.add(pts, _truth_points(world, p.segment_id, np.arange(pts.size) * 1.0))
    return err


def anchor_errors(
    world: World, results: Sequence[TripResult], with_offset: bool
) -> tuple[ErrorSample, float]:
    """Indiv-Anch (or -No-Off) errors on the 2 m grid, and the anchor density per 500 m."""
    err = ErrorSample()
    n_anch, length = 0, 0.0
    for r in results:
        for p in r.passes:
            a = p.anchor_deg.astype(float) - (p.direction * p.offset_deg if with_offset else 0.0)
            x = (p.anchor_i0 + np.arange(a.size) + 0.5) * p.anchor_step_m
            t = _truth_points(world, p.segment_id, x)
            ok = np.isfinite(a) & np.isfinite(t)
            err.ae.append(np.abs(a - t)[ok])
            err.evaluated_m += float(ok.sum()) * p.anchor_step_m
            err.travelled_m += float(np.isfinite(t).sum()) * p.anchor_step_m
            n_anch += int(np.isfinite(a).sum())
            length += float(np.isfinite(p.gyro_deg).sum()) * p.profile_step_m
    return err, (n_anch / length * 500.0 if length else 0.0)


def _by_segment(
    results: Sequence[TripResult], trip_ids: set[str] | None = None
) -> dict[str, list[PassProduct]]:
    out: dict[str, list[PassProduct]] = {}
    for r in results:
        if trip_ids is not None and r.trip_id not in trip_ids:
            continue
        for p in r.passes:
            out.setdefault(p.segment_id, []).append(p)
    return out


@dataclass
class AggErrors:
    profile: ErrorSample
    anchors: ErrorSample
    estimates: dict[str, Any]


def aggregate_errors(
    world: World,
    results: Sequence[TripResult],
    params: EstimationParams,
    method: AggregationMethod | None = None,
    offsets: dict[str, float] | None = None,
    trip_ids: set[str] | None = None,
) -> AggErrors:
    prm = (
        params
        if method is None
        else replace(params, aggregation=replace(params.aggregation, method=method))
    )
    prof, anch = ErrorSample(), ErrorSample()
    ests: dict[str, Any] = {}
    for sid, passes in sorted(_by_segment(results, trip_ids).items()):
        seg = world.network.segment(sid)
        out = aggregate_segment_with_stages(sid, seg.length_m, passes, offsets, prm)
        if out is None:
            continue
        est, _ = out
        ests[sid] = est
        x = np.arange(est.grade_deg.size) * est.step_m
        prof.add(est.grade_deg, _truth_points(world, sid, x), est.step_m)
        xa = (np.arange(est.anchors_deg.size) + 0.5) * passes[0].anchor_step_m
        ta = _truth_points(world, sid, xa)
        ok = np.isfinite(est.anchors_deg) & np.isfinite(ta)
        anch.ae.append(np.abs(est.anchors_deg - ta)[ok])
        anch.evaluated_m += float(ok.sum()) * passes[0].anchor_step_m
        anch.travelled_m += float(np.isfinite(ta).sum()) * passes[0].anchor_step_m
    return AggErrors(prof, anch, ests)


def dem_errors(
    world: World, segment_ids: Sequence[str], window_m: float
) -> tuple[ErrorSample, dict[str, np.ndarray]]:
    """The DEM baseline: Eq. 6 along the map-matched path (the segments' centre lines)."""
    err = ErrorSample()
    grades: dict[str, np.ndarray] = {}
    for sid in segment_ids:
        seg = world.network.segment(sid)
        i = world.network.index_of(sid)
        x = np.arange(0.0, seg.length_m + 1e-9, 1.0)
        lon, lat = world.network.lonlat_at(np.full(x.size, i), x)
        g = grade_from_elevation(x, world.dem.elevation_m(lon, lat), window_m)
        grades[sid] = g
        err.add(g, _truth_points(world, sid, x))
    return err, grades


def third_errors(
    world: World, processed: Processed, cutoff_hz: float | None = None
) -> tuple[ErrorSample, dict[str, list[np.ndarray]]]:
    """3RD per pass, binned on the same segment grids as ours."""
    from app.evaluation import baselines

    cutoff = baselines.THIRD_CUTOFF_HZ if cutoff_hz is None else cutoff_hz
    err = ErrorSample()
    per_seg: dict[str, list[np.ndarray]] = {}
    for r in processed.results:
        sig = processed.signals.get(r.trip_id)
        if sig is None or r.status != "processed":
            continue
        theta = third_pitch_deg(sig, cutoff)
        match = sig.extras["match"]
        for mp in match.passes:
            seg = world.network.segments[mp.segment_index]
            sl = slice(mp.start, mp.stop)
            d = match.distance_m[sl]
            ok = np.isfinite(d) & sig.use[sl]
            if ok.sum() < 10:
                continue
            n = int(np.ceil(seg.length_m))
            idx = np.clip(np.floor(d[ok]).astype(np.int64), 0, n - 1)
            cnt = np.bincount(idx, minlength=n)
            tot = np.bincount(idx, weights=mp.direction * theta[sl][ok], minlength=n)
            row = np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)
            pts = profile_points(row, 1.0, 1.0, seg.length_m)
            per_seg.setdefault(seg.segment_id, []).append(pts)
            err.add(pts, _truth_points(world, seg.segment_id, np.arange(pts.size) * 1.0))
    return err, per_seg


def paper_offsets(
    results: Sequence[TripResult], params: EstimationParams
) -> tuple[dict[str, dict[str, float]], dict[str, list[tuple[int, int]]]]:
    """Sec. 4.2 as written: similarity averaged over trips per segment, regions above
    s_thresh, Eq. 8 per trip and region; each pass takes its trip's offset from the nearest
    region in time. Returns (trip_id -> {segment_id: offset}, segment_id -> regions as
    anchor-bin ranges), the regions also serving Fig. 15a."""
    by_seg = _by_segment(results)
    regions: dict[str, list[tuple[int, int]]] = {}
    for sid, passes in by_seg.items():
        m = max(p.anchor_i0 + p.similarity.size for p in passes)
        stack = np.full((len(passes), m), np.nan)
        for k, p in enumerate(passes):
            stack[k, p.anchor_i0 : p.anchor_i0 + p.similarity.size] = p.similarity
        cnt = np.isfinite(stack).sum(axis=0)
        mean_sim = np.where(cnt > 0, np.nansum(stack, axis=0) / np.maximum(cnt, 1), np.nan)
        regions[sid] = high_similarity_regions(mean_sim, passes[0].anchor_step_m, params.offset)
    out: dict[str, dict[str, float]] = {}
    for r in results:
        found: list[tuple[float, float]] = []
        for p in r.passes:
            for a, b in regions.get(p.segment_id, []):
                lo, hi = a - p.anchor_i0, b - p.anchor_i0
                if hi <= 0 or lo >= p.anchor_deg.size:
                    continue
                lo, hi = max(lo, 0), min(hi, p.anchor_deg.size)
                # the pass's anchors are in the geometry direction: back to travel direction
                o = paper_offset(
                    p.direction * p.anchor_deg[lo:hi].astype(float),
                    p.direction * p.dem_grade_deg[lo:hi].astype(float),
                    params.offset.min_region_anchors,
                )
                if o is not None:
                    found.append((0.5 * (p.t_start_s + p.t_end_s), o))
        per_pass: dict[str, float] = {}
        if found:
            times = np.array([f[0] for f in found])
            vals = np.array([f[1] for f in found])
            for p in r.passes:
                per_pass[p.segment_id] = float(
                    vals[int(np.argmin(np.abs(times - 0.5 * (p.t_start_s + p.t_end_s))))]
                )
        out[r.trip_id] = per_pass
    return out, regions


def with_pass_offsets(
    results: Sequence[TripResult],
    offsets: dict[str, dict[str, float]] | None,
    params: EstimationParams,
) -> list[TripResult]:
    """Copies of the results whose passes carry other offsets (None: no offset), Indiv-Prof
    recomputed accordingly."""
    out = []
    for r in results:
        passes = []
        for p in r.passes:
            q = replace(
                p,
                offset_deg=0.0
                if offsets is None
                else offsets.get(r.trip_id, {}).get(p.segment_id, 0.0),
            )
            indiv_profile(q, params)
            passes.append(q)
        out.append(replace(r, passes=passes))
    return out


def summary(e: ErrorSample) -> dict[str, Any]:
    """The 50/90 % figures, and the error quantiles (0, 1, ..., 100 %) so that seeds can be
    pooled metre by metre afterwards."""
    s = e.summary()
    out: dict[str, Any] = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in s.items()}
    q = np.linspace(0.0, 1.0, 101)
    for key, x in (("q_ae", e.ae_all), ("q_ge", e.ge_all)):
        out[key] = np.round(np.quantile(x, q), 4).tolist() if x.size else []
    return out


def _weighted_quantile(values: np.ndarray, weights: np.ndarray, q: float) -> float:
    order = np.argsort(values)
    v, w = values[order], weights[order]
    c = np.cumsum(w)
    return float(np.interp(q * c[-1], c - 0.5 * w, v))


def pool_summaries(vals: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Pool per-seed summaries over all their metres of road: the mixture of their error
    distributions (each seed weighted by the metres it evaluated)."""
    ev = np.array([float(v.get("evaluated_m") or 0.0) for v in vals])
    out: dict[str, Any] = {"evaluated_m": round(float(ev.sum()), 1), "seeds": len(vals)}
    for key, names in (("q_ae", ("ae50_deg", "ae90_deg")), ("q_ge", ("ge50_deg", "ge90_deg"))):
        parts = [(np.asarray(v[key]), e) for v, e in zip(vals, ev, strict=True) if v.get(key)]
        if not parts:
            continue
        x = np.concatenate([p for p, _ in parts])
        w = np.concatenate([np.full(p.size, e / p.size) for p, e in parts])
        out[names[0]] = round(_weighted_quantile(x, w, 0.5), 4)
        out[names[1]] = round(_weighted_quantile(x, w, 0.9), 4)
    means = [(v.get("ae_mean_deg"), e) for v, e in zip(vals, ev, strict=True)]
    good = [(m, e) for m, e in means if m is not None and e > 0]
    if good:
        out["ae_mean_deg"] = round(
            float(np.average([m for m, _ in good], weights=[e for _, e in good])), 4
        )
    travelled = sum(
        float(v["evaluated_m"]) / float(v["coverage"]) for v in vals if v.get("coverage")
    )
    if travelled > 0:
        out["coverage"] = round(float(ev.sum()) / travelled, 4)
    return out


def cdf(e: ErrorSample, which: str = "ae", n: int = 200) -> dict[str, list[float]]:
    x = np.sort(e.ae_all if which == "ae" else e.ge_all)
    if x.size == 0:
        return {"x": [], "p": []}
    q = np.linspace(0, 1, n)
    return {"x": np.round(np.quantile(x, q), 4).tolist(), "p": np.round(q, 4).tolist()}


SITUATION_NAMES = {0: "normal", 1: "lot loop", 2: "short steep ramp", 3: "tight turn, hill bottom"}


def trip_only_errors(
    world: World, results: Sequence[TripResult], signals: dict[str, Any]
) -> dict[str, ErrorSample]:
    """The trip-only profiles (each trip's own grade along its path, `TripResult.track`)
    against the simulator's per-sample truth, overall and per situation (issue 9: lot loops,
    short ramps, tight turns at the bottom of a hill). Empty without per-sample truth."""
    out: dict[str, ErrorSample] = {}
    for r in results:
        truth = world.series.get(r.trip_id)
        sig = signals.get(r.trip_id)
        if truth is None or sig is None or r.track is None:
            continue
        t_abs = r.track.time_s + sig.t_s[0]
        true_deg = np.interp(t_abs, truth["t_s"], truth["road_grade_deg"])
        idx = np.clip(np.searchsorted(truth["t_s"], t_abs), 0, truth["t_s"].size - 1)
        code = truth["situation"][idx]
        out.setdefault("all", ErrorSample()).add(r.track.grade_deg, true_deg, r.track.step_m)
        for k, name in SITUATION_NAMES.items():
            if (code == k).any():
                est = np.where(code == k, r.track.grade_deg, np.nan)
                out.setdefault(name, ErrorSample()).add(est, true_deg, r.track.step_m)
    return out


def _pass_situation_points(
    p: PassProduct, truth: dict[str, np.ndarray], length_m: float
) -> np.ndarray:
    """(k,) the situation code (`SITUATION_NAMES`) at the pass's segment's 1 m points, from the
    truth series at each profile bin's time (its nearest bin with a time); -1 off the pass."""
    t_bins = p.t_start_s + p.time_s.astype(float)
    has = np.flatnonzero(np.isfinite(t_bins))
    pts_m = np.arange(int(np.floor(length_m + 1e-9)) + 1) * 1.0
    out = np.full(pts_m.size, -1, dtype=np.int64)
    if has.size == 0:
        return out
    idx = np.clip(np.searchsorted(truth["t_s"], t_bins[has]), 0, truth["t_s"].size - 1)
    code = truth["situation"][idx].astype(np.int64)
    centre_m = (p.profile_i0 + has + 0.5) * p.profile_step_m
    near = np.clip(np.searchsorted(centre_m, pts_m), 1, max(centre_m.size - 1, 1))
    left = np.maximum(near - 1, 0)
    right = np.minimum(near, centre_m.size - 1)
    pick = np.where(np.abs(pts_m - centre_m[left]) <= np.abs(centre_m[right] - pts_m), left, right)
    inside = (pts_m >= p.start_m) & (pts_m <= p.end_m)
    out[inside] = code[pick[inside]]
    return out


def pass_situation_errors(
    world: World, results: Sequence[TripResult], agg: AggErrors
) -> dict[str, dict[str, ErrorSample]]:
    """Indiv-Prof and Agg-Prof-Final split by situation (issue 9 item 5), against the segment
    truth at every metre: a pass's metre takes the situation the simulator labelled the car in
    there; a segment's metre the situation of any pass over it (a lot loop, a ramp, a tight
    turn is a place). Empty without per-sample truth."""
    indiv: dict[str, ErrorSample] = {}
    seg_codes: dict[str, np.ndarray] = {}
    for r in results:
        truth = world.series.get(r.trip_id)
        if truth is None:
            continue
        for p in r.passes:
            seg = world.network.segment(p.segment_id)
            code = _pass_situation_points(p, truth, seg.length_m)
            prev = seg_codes.get(p.segment_id)
            seg_codes[p.segment_id] = code if prev is None else np.maximum(prev, code)
            row = _pass_row(p, p.indiv_deg.astype(float), p.profile_step_m, seg.length_m)
            pts = profile_points(row, p.profile_step_m, 1.0, seg.length_m)
            true = _truth_points(world, p.segment_id, np.arange(pts.size) * 1.0)
            _add_by_situation(indiv, pts, true, code[: pts.size])
    aggregate: dict[str, ErrorSample] = {}
    for sid, est in agg.estimates.items():
        at_seg = seg_codes.get(sid)
        if at_seg is None:
            continue
        x = np.arange(est.grade_deg.size) * est.step_m
        true = _truth_points(world, sid, x)
        k = np.full(est.grade_deg.size, -1, dtype=np.int64)
        k[: min(at_seg.size, k.size)] = at_seg[: k.size]
        _add_by_situation(aggregate, est.grade_deg, true, k, est.step_m)
    return {"Indiv-Prof": indiv, "Agg-Prof-Final": aggregate} if seg_codes else {}


def _add_by_situation(
    out: dict[str, ErrorSample],
    est_deg: np.ndarray,
    true_deg: np.ndarray,
    code: np.ndarray,
    step_m: float = 1.0,
) -> None:
    out.setdefault("all", ErrorSample()).add(est_deg, true_deg, step_m)
    for k, name in SITUATION_NAMES.items():
        if (code == k).any():
            out.setdefault(name, ErrorSample()).add(
                np.where(code == k, est_deg, np.nan), true_deg, step_m
            )


@dataclass(frozen=True)
class LevelVariant:
    """Which height sources a trip's level may use (issue 9: with and without each)."""

    name: str
    dem: bool
    barometer: bool
    gnss_altitude: bool
    joint: bool = True  # False: the paper's DEM-only offset


LEVEL_VARIANTS: tuple[LevelVariant, ...] = (
    LevelVariant("all sources (default)", True, True, True),
    LevelVariant("DEM only (as the paper)", True, False, False, joint=False),
    LevelVariant("DEM + barometer", True, True, False),
    LevelVariant("no DEM: barometer + GNSS", False, True, True),
    LevelVariant("no DEM: barometer only", False, True, False),
    LevelVariant("no DEM: GNSS altitude only", False, False, True),
    LevelVariant("no source (no offset)", False, False, False),
)


def _with_sources(trip: Trip, barometer: bool, gnss_altitude: bool) -> Trip:
    gps = trip.gps
    if not gnss_altitude:
        gps = replace(gps, altitude_m=np.full(gps.t_s.size, np.nan))
    return replace(trip, gps=gps, barometer=trip.barometer if barometer else None)


def level_variants(
    world: World, params: EstimationParams, default: Sequence[TripResult], step: Progress
) -> dict[str, Any]:
    """Indiv-Prof and Agg-Prof-Final for every `LEVEL_VARIANTS` entry, and which sources
    carried the level (offset_method counts, mean share per source)."""
    out: dict[str, Any] = {
        "barometer_trips": sum(t.barometer is not None for t in world.trips),
        "trips": len(world.trips),
        "variants": {},
    }
    for v in LEVEL_VARIANTS:
        if v.dem and v.barometer and v.gnss_altitude and v.joint:
            ok = list(default)
        else:
            prm = replace(params, height=replace(params.height, enabled=v.joint))
            trips = [_with_sources(t, v.barometer, v.gnss_altitude) for t in world.trips]
            run = process_all(world, trips, prm, keep=False, progress=step, with_dem=v.dem)
            ok = [r for r in run.results if r.status == "processed"]
        methods: dict[str, int] = {}
        shares: dict[str, list[float]] = {}
        for r in ok:
            methods[r.offset_method] = methods.get(r.offset_method, 0) + 1
            for name, rep in r.level_sources.items():
                shares.setdefault(name, []).append(float(rep["share"]))
        out["variants"][v.name] = {
            "Indiv-Prof": summary(indiv_errors(world, ok)),
            "Agg-Prof-Final": summary(aggregate_errors(world, ok, params).profile),
            "offset_methods": methods,
            "mean_share": {k: round(float(np.mean(x)), 3) for k, x in sorted(shares.items())},
        }
    return out


def evaluate_world(
    world: World, params: EstimationParams, progress: Progress | None = None, seed: int = 0
) -> dict[str, Any]:
    """Every number of the report for one world."""
    res: dict[str, Any] = {"world": world.name, **world.meta}
    res.pop("truth_trips", None)
    n_trips = len(world.trips)

    def step(msg: str) -> None:
        if progress:
            progress(msg)

    base = process_all(world, world.trips, params, keep=True, progress=step)
    ok = [r for r in base.results if r.status == "processed"]
    res["trips"] = {
        "processed": len(ok),
        "rejected": {r.trip_id: r.reason for r in base.results if r.status != "processed"},
    }
    res["offsets"] = {
        r.trip_id: {"estimated_deg": round(r.offset_deg, 4), "method": r.offset_method} for r in ok
    }
    res["suspension_k"] = {r.trip_id: round(r.suspension_k_deg_per_mps2, 4) for r in ok}
    gps_params = replace(params, speed_source="gps")
    gps = process_all(world, world.trips, gps_params, keep=False, progress=step)
    gps_ok = [r for r in gps.results if r.status == "processed"]

    methods: dict[str, ErrorSample] = {}
    agg = aggregate_errors(world, ok, params)
    seg_ids = sorted(agg.estimates)
    methods["DEM"], dem_grades = dem_errors(world, seg_ids, DEM_BASELINE_WINDOW_M)
    methods[f"DEM-{DEM_SMOOTH_WINDOW_M:.0f}m"], _ = dem_errors(world, seg_ids, DEM_SMOOTH_WINDOW_M)
    methods["3RD"], third_by_seg = third_errors(world, base)
    methods["Indiv-Prof"] = indiv_errors(world, ok)
    methods["Indiv-Prof-GPS"] = indiv_errors(world, gps_ok)
    methods["Agg-Prof-Final"] = agg.profile
    agg_gps = aggregate_errors(world, gps_ok, gps_params)
    methods["Agg-Prof-Final-GPS"] = agg_gps.profile
    res["methods"] = {k: summary(v) for k, v in methods.items()}
    res["cdf_ae"] = {k: cdf(v, "ae") for k, v in methods.items()}
    res["cdf_ge"] = {k: cdf(v, "ge") for k, v in methods.items()}
    step("baselines and main methods")

    # Table 1: the acc/jerk threshold sweep
    table1 = []
    for acc_t, jerk_t in TABLE1_SETTINGS:
        prm = replace(
            params, anchors=replace(params.anchors, acc_thresh_mps2=acc_t, jerk_thresh_mps3=jerk_t)
        )
        if (acc_t, jerk_t) == (params.anchors.acc_thresh_mps2, params.anchors.jerk_thresh_mps3):
            rr = ok
        else:
            rr = [
                r
                for r in process_all(world, world.trips, prm, keep=False, progress=step).results
                if r.status == "processed"
            ]
        ia, density = anchor_errors(world, rr, True)
        ap = aggregate_errors(world, rr, prm).profile
        table1.append(
            {
                "acc_thresh_mps2": acc_t,
                "jerk_thresh_mps3": jerk_t,
                "density_per_500m": round(density, 2),
                "indiv_anch_mean_ae_deg": round(float(ia.ae_all.mean()), 4)
                if ia.ae_all.size
                else None,
                "agg_prof_final_mean_ae_deg": round(float(ap.ae_all.mean()), 4)
                if ap.ae_all.size
                else None,
            }
        )
    res["table1"] = table1

    # Fig. 15: offset correction
    po, regions = paper_offsets(ok, params)
    sel_err, all_err = ErrorSample(), ErrorSample()
    for sid, g in dem_grades.items():
        x = np.arange(g.size) * 1.0
        t = _truth_points(world, sid, x)
        all_err.add(g, t)
        mask = np.zeros(g.size, dtype=bool)
        step_a = 2.0
        for a, b in regions.get(sid, []):
            mask[int(a * step_a) : int(b * step_a)] = True
        gg = np.where(mask, g, np.nan)
        sel_err.add(gg, t)
    res["offset_regions"] = {
        "dem_in_regions": summary(sel_err),
        "dem_whole_route": summary(all_err),
        "regions_m": round(sel_err.evaluated_m, 1),
        "route_m": round(all_err.evaluated_m, 1),
        "cdf_in_regions": cdf(sel_err),
        "cdf_whole_route": cdf(all_err),
    }
    no_off = with_pass_offsets(ok, None, params)
    paper_off = with_pass_offsets(ok, po, params)
    ia_no, _ = anchor_errors(world, ok, False)
    ia, _ = anchor_errors(world, ok, True)
    agg_no = aggregate_errors(world, no_off, params)
    agg_paper = aggregate_errors(world, paper_off, params)
    res["offset_correction"] = {
        "Indiv-Anch-No-Off": summary(ia_no),
        "Indiv-Anch": summary(ia),
        "Agg-Anch-No-Off": summary(agg_no.anchors),
        "Agg-Anch": summary(agg.anchors),
        "Agg-Prof-Final-No-Off": summary(agg_no.profile),
        "Agg-Prof-Final": summary(agg.profile),
        "Indiv-Prof-Paper-Off": summary(indiv_errors(world, paper_off)),
        "Agg-Prof-Final-Paper-Off": summary(agg_paper.profile),
    }
    res["cdf_offset"] = {
        "Indiv-Anch-No-Off": cdf(ia_no),
        "Indiv-Anch": cdf(ia),
        "Agg-Anch-No-Off": cdf(agg_no.anchors),
        "Agg-Anch": cdf(agg.anchors),
        "Agg-Prof-Final-No-Off": cdf(agg_no.profile),
        "Agg-Prof-Final": cdf(agg.profile),
    }
    step("offset analysis")

    # Fig. 17 and beyond: truth discovery methods, number of trips
    agg_avg = aggregate_errors(world, ok, params, method="mean")
    td = {
        "CRH": agg,
        "AVG": agg_avg,
        "GTM": aggregate_errors(world, ok, params, method="gtm"),
        "CATD": aggregate_errors(world, ok, params, method="catd"),
        "MEDIAN": aggregate_errors(world, ok, params, method="median"),
    }
    res["aggregation"] = {
        k: {"anchors": summary(v.anchors), "profile": summary(v.profile)} for k, v in td.items()
    }
    res["cdf_aggregation"] = {
        "Agg-Anch-CRH": cdf(agg.anchors),
        "Agg-Anch-AVG": cdf(agg_avg.anchors),
        "Indiv-Anch": cdf(ia),
        "Agg-Prof-Final-CRH": cdf(agg.profile),
        "Agg-Prof-Final-AVG": cdf(agg_avg.profile),
        "Indiv-Prof": cdf(methods["Indiv-Prof"]),
    }
    rng = np.random.default_rng(seed + 991)
    by_count = []
    ids = [r.trip_id for r in ok]
    for k in (c for c in TRIP_COUNTS if c <= len(ids)):
        draws = 1 if k == len(ids) else 5
        s50, s90 = [], []
        for _ in range(draws):
            sub = set(rng.choice(ids, size=k, replace=False).tolist())
            e = aggregate_errors(world, ok, params, trip_ids=sub).profile.summary()
            if e["ae50_deg"] is not None:
                s50.append(float(e["ae50_deg"]))
                s90.append(float(e["ae90_deg"] or 0.0))
        by_count.append(
            {
                "n_trips": k,
                "ae50_deg": round(float(np.mean(s50)), 4) if s50 else None,
                "ae90_deg": round(float(np.mean(s90)), 4) if s90 else None,
                "draws": draws,
            }
        )
    res["trips_vs_accuracy"] = by_count
    step("aggregation analysis")

    if world.bad_source_trips is not None:
        bad = process_all(world, world.bad_source_trips, params, keep=False, progress=step)
        bad_ok = [r for r in bad.results if r.status == "processed"]
        loose = [t["trip_id"] for t in world.meta.get("truth_trips", []) if t.get("loose_mount")]
        res["bad_source"] = {
            "description": "the same fleet with one phone in a loose holder",
            "CRH": summary(aggregate_errors(world, bad_ok, params).profile),
            "AVG": summary(aggregate_errors(world, bad_ok, params, method="mean").profile),
            "GTM": summary(aggregate_errors(world, bad_ok, params, method="gtm").profile),
            "CATD": summary(aggregate_errors(world, bad_ok, params, method="catd").profile),
            "clean_CRH": summary(agg.profile),
            "loose_trip": loose,
        }
    # the trip-only profiles against the per-sample truth, by situation
    res["trip_only"] = {k: summary(v) for k, v in trip_only_errors(world, ok, base.signals).items()}
    # ...and the passes on road segments, single-trip and aggregated
    res["passes_by_situation"] = {
        method: {k: summary(v) for k, v in by.items()}
        for method, by in pass_situation_errors(world, ok, agg).items()
    }
    # issue 9: the level with and without each height source
    res["levels"] = level_variants(world, params, ok, step)
    step("level variants")
    # Fig. 11: individual segment profiles (the bridge, the underpass, the longest segment)
    res["segment_profiles"] = _segment_profiles(world, agg, dem_grades, third_by_seg)
    res["n_trips"] = n_trips
    return res


def _segment_profiles(
    world: World,
    agg: AggErrors,
    dem_grades: dict[str, np.ndarray],
    third: dict[str, list[np.ndarray]],
) -> list[dict[str, Any]]:
    tm = world.truth.meta
    picks: list[tuple[str, str]] = []
    loop_ids = tm.get("loop_road_ids", [])
    bridge, under = tm.get("bridge_loop_m"), tm.get("underpass_loop_m")

    def seg_at_loop(s_loop: float | None) -> str | None:
        if s_loop is None or not loop_ids:
            return None
        # find the segment whose road and extent contain this loop distance
        for sid, _est in agg.estimates.items():
            seg = world.network.segment(sid)
            road = world.truth.roads.get(seg.road_id)
            if road is None or seg.road_id not in loop_ids:
                continue
            first = np.asarray(seg.coords_lonlat[0])
            last = np.asarray(seg.coords_lonlat[-1])
            s0 = road.vertex_s_m[int(np.argmin(np.hypot(*(road.vertex_lonlat - first).T)))]
            s1 = road.vertex_s_m[int(np.argmin(np.hypot(*(road.vertex_lonlat - last).T)))]
            # road start along the loop: loop roads are consecutive from s = 0
            offset = 0.0
            for rid in loop_ids:
                if rid == seg.road_id:
                    break
                offset += world.truth.roads[rid].vertex_s_m[-1]
            lo, hi = sorted((offset + s0, offset + s1))
            if lo <= s_loop <= hi:
                return sid
        return None

    if isinstance(bridge, list | tuple):
        sid = seg_at_loop(0.5 * (bridge[0] + bridge[1]))
        if sid:
            picks.append((sid, "bridge"))
    sid = seg_at_loop(under)
    if sid:
        picks.append((sid, "underpass"))
    longest = max(agg.estimates, key=lambda k: world.network.segment(k).length_m, default=None)
    if longest and all(longest != p[0] for p in picks):
        picks.append((longest, "longest segment"))
    out = []
    for sid, label in picks:
        est = agg.estimates[sid]
        seg = world.network.segment(sid)
        x = np.arange(est.grade_deg.size) * est.step_m
        rows = third.get(sid, [])
        third_mean = None
        if rows:
            m = min(len(r) for r in rows)
            stack = np.vstack([r[:m] for r in rows])
            cnt = np.isfinite(stack).sum(axis=0)
            third_mean = np.where(cnt > 0, np.nansum(stack, axis=0) / np.maximum(cnt, 1), np.nan)

        def clean(a: np.ndarray | None) -> list[float | None] | None:
            if a is None:
                return None
            return [None if not np.isfinite(v) else round(float(v), 4) for v in a]

        out.append(
            {
                "segment_id": sid,
                "label": label,
                "length_m": round(seg.length_m, 1),
                "x_m": np.round(x, 2).tolist(),
                "truth_deg": clean(_truth_points(world, sid, x)),
                "ours_deg": clean(est.grade_deg),
                "dem_deg": clean(dem_grades.get(sid)),
                "third_deg": clean(third_mean),
            }
        )
    return out


def combine(per_world: list[dict[str, Any]]) -> dict[str, Any]:
    """Pool the worlds (seeds) over all their metres of road (see `pool_summaries`)."""

    def pool(path: Sequence[str]) -> dict[str, Any] | None:
        vals = []
        for w in per_world:
            cur: Any = w
            for p in path:
                cur = cur.get(p) if isinstance(cur, dict) else None
                if cur is None:
                    break
            if isinstance(cur, dict):
                vals.append(cur)
        return pool_summaries(vals) if vals else None

    out: dict[str, Any] = {"methods": {}}
    for name in per_world[0]["methods"]:
        out["methods"][name] = pool(["methods", name])
    out["offset_correction"] = {
        k: pool(["offset_correction", k]) for k in per_world[0]["offset_correction"]
    }
    out["aggregation"] = {
        k: {
            "anchors": pool(["aggregation", k, "anchors"]),
            "profile": pool(["aggregation", k, "profile"]),
        }
        for k in per_world[0]["aggregation"]
    }
    names = [
        k for k in per_world[0].get("trip_only", {}) if all(k in w["trip_only"] for w in per_world)
    ]
    out["trip_only"] = {k: pool(["trip_only", k]) for k in names}
    if all(w.get("passes_by_situation") for w in per_world):
        out["passes_by_situation"] = {
            method: {
                k: pool(["passes_by_situation", method, k])
                for k in by
                if all(k in w["passes_by_situation"][method] for w in per_world)
            }
            for method, by in per_world[0]["passes_by_situation"].items()
        }
    if all("levels" in w for w in per_world):
        out["levels"] = {
            name: {
                k: pool(["levels", "variants", name, k]) for k in ("Indiv-Prof", "Agg-Prof-Final")
            }
            for name in per_world[0]["levels"]["variants"]
        }
    if all("bad_source" in w for w in per_world):
        out["bad_source"] = {
            k: pool(["bad_source", k]) for k in ("CRH", "AVG", "GTM", "CATD", "clean_CRH")
        }
    return out
