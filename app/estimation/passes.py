"""Per-pass products: one trip's traversal of one road segment on the segment's fixed grids.

Every matched pass (`app.matching`) becomes a `PassProduct` (see `app.estimation.products` for
the grids): the gyroscope profile on the 20 cm grid, the anchors (Sec. 4.1.1) and the DEM
grade (Eq. 6) on the 2 m grid, the shape similarity (Sec. 4.2, Eq. 7) and Indiv-Prof, the pass
drift-corrected against its own offset-corrected anchors (Sec. 4.1.2).
"""

from __future__ import annotations

from collections.abc import Callable, MutableMapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from app.estimation.drift import correct_profile
from app.estimation.grid import bin_mean, bin_means_bridged, coarse_mean
from app.estimation.offset import high_similarity_regions, paper_offset, similarities
from app.estimation.params import EstimationParams
from app.estimation.products import PassProduct

if TYPE_CHECKING:
    from app.elevation import Dem
    from app.matching import MatchResult
    from app.roads import RoadNetwork


@dataclass
class DemSegmentCache:
    """DEM grade (Eq. 6) per segment on the anchor grid, computed once per segment.

    window_m : Eq. 6's distance D; step_m : the anchor grid's step.
    """

    dem: Dem
    window_m: float
    step_m: float
    grades: MutableMapping[str, np.ndarray] = field(default_factory=dict)

    @classmethod
    def for_params(cls, dem: Dem, params: EstimationParams) -> DemSegmentCache:
        """The cache the per-trip stage uses with `params` (Eq. 6 window, anchor grid)."""
        return cls(dem, params.offset.dem_grade_window_m, params.anchors.bin_m)

    def grade(self, network: RoadNetwork, seg_index: int) -> np.ndarray:
        """(m,) DEM grade in degrees at the centres of the segment's anchor bins."""
        from app.elevation import grade_from_elevation

        seg = network.segments[seg_index]
        got = self.grades.get(seg.segment_id)
        if got is None:
            m = int(np.ceil(seg.length_m / self.step_m))
            x = (np.arange(m) + 0.5) * self.step_m
            lon, lat = network.lonlat_at(seg_index, np.minimum(x, seg.length_m))
            elev = self.dem.elevation_m(lon, lat)
            got = grade_from_elevation(x, elev, self.window_m)
            self.grades[seg.segment_id] = got
        return got


def drift_corrected_pass(
    gyro_deg: np.ndarray,
    profile_i0: int,
    profile_step_m: float,
    moving_time_s: np.ndarray | None,
    direction: int,
    anchor_deg: np.ndarray,
    anchor_i0: int,
    anchor_step_m: float,
    length_m: float,
    params: EstimationParams,
) -> np.ndarray | None:
    """Sec. 4.1.2 (Eq. 7) for one pass: its gyro profile drift-corrected against anchors.

    Parameters
    ----------
    gyro_deg : (n,) the pass's gyro grade on the profile grid (step `profile_step_m`, first bin
        `profile_i0`), in the segment's geometry direction.
    moving_time_s : (n,) the pass's moving time per profile bin (s; `PassProduct.moving_time_s`)
        or None. With it and `drift.pass_clock` = "moving_time" the drift is linear in moving
        time between Eq. 7's knots, as on the trip's own track (`drift.correct_profile`, ours).
    direction : +1 or -1, the pass's direction of travel along the geometry (moving time runs
        backwards along a pass driven against it).
    anchor_deg : (m,) anchors on the anchor grid (step `anchor_step_m`, first bin `anchor_i0`):
        the pass's own (Indiv-Prof) or the aggregated ones over its extent (Agg-Anch-Prof).
    length_m : R_L of Eq. 7's window (m).

    Returns the corrected (n,) profile (deg), or None without a usable anchor.
    """
    factor = round(anchor_step_m / profile_step_m)
    m = anchor_deg.size
    x = (profile_i0 + np.arange(gyro_deg.size) + 0.5) * profile_step_m
    xa = (anchor_i0 + np.arange(m) + 0.5) * anchor_step_m
    g2 = coarse_mean(gyro_deg, profile_i0, factor, anchor_i0, m)
    clock = clock_2m = None
    if moving_time_s is not None and params.drift.pass_clock == "moving_time":
        # increasing along the geometry direction, as the profile grid runs (a drift linear in
        # time is linear in minus time)
        clock = float(direction) * np.asarray(moving_time_s, dtype=float)
        clock_2m = coarse_mean(clock, profile_i0, factor, anchor_i0, m)
    return correct_profile(gyro_deg, x, anchor_deg, xa, g2, length_m, params.drift, clock, clock_2m)


def pass_products(
    trip_id: str,
    source_id: str,
    network: RoadNetwork,
    match: MatchResult,
    t_s: np.ndarray,
    use: np.ndarray,
    stable: np.ndarray,
    gyro_pitch_deg: np.ndarray,
    acc_pitch_deg: np.ndarray,
    cache: DemSegmentCache | None,
    offset_deg: float,
    params: EstimationParams,
    moving_time_s: np.ndarray | None = None,
    samples: Callable[[int], int] = int,
) -> list[PassProduct]:
    """One `PassProduct` per matched pass with enough usable samples.

    Parameters
    ----------
    t_s, use, stable, gyro_pitch_deg, acc_pitch_deg : (n,) per sample of the timeline: time
        (s), usable (not trimmed, no gap), stable driving (an anchor sample), the gyro pitch
        (Eq. 1, suspension removed, arbitrary level) and the accelerometer pitch (Eq. 2-5), deg.
    moving_time_s : (n,) per sample, the moving time (s: the clock stands still at the stops,
        where the gyro rate is zeroed; `track.moving_clock`), or None (no `moving_time_s` on
        the passes, their drift linear in distance).
    cache : DEM grades per segment, or None without a DEM (then no similarity).
    samples : a parameter's sample count at the timeline's rate (`Timeline.samples`).
    offset_deg : the trip's offset (Sec. 4.2) in its direction of travel.

    A pass is dropped with fewer than `aggregation.min_pass_samples` usable samples or shorter
    than `matching.min_pass_m`. Grades are sign-flipped into the segment's geometry direction.
    """
    ps = params.aggregation.profile_bin_m
    asz = params.anchors.bin_m
    factor = round(asz / ps)
    out: list[PassProduct] = []
    # (pass, its DEM grade, its drift-corrected gyro grade) on the anchor grid
    compared: list[tuple[PassProduct, np.ndarray, np.ndarray]] = []
    for mp in match.passes:
        sl = slice(mp.start, mp.stop)
        use_p = use[sl]
        if use_p.sum() < samples(params.aggregation.min_pass_samples):
            continue
        seg = network.segments[mp.segment_index]
        d = match.distance_m[sl]
        sign = float(mp.direction)
        ok = use_p & np.isfinite(d)
        if not ok.any():
            continue
        along_m = np.clip(d, 0.0, seg.length_m - 1e-6)
        pos = along_m / ps
        pidx = np.floor(pos).astype(np.int64)
        i0 = int(pidx[ok].min())
        n = int(pidx[ok].max()) - i0 + 1
        if n * ps < params.matching.min_pass_m:
            continue
        tt = t_s[sl]
        series = [sign * gyro_pitch_deg[sl], tt - tt[0]]
        if moving_time_s is not None:
            mt = moving_time_s[sl]
            series.append(mt - mt[0])
        gyro, tbin, *rest = bin_means_bridged(np.where(ok, pos - i0, -1.0), ok, n, *series)
        mbin = rest[0] if rest else None
        aidx = np.floor(along_m / asz).astype(np.int64)
        j0 = i0 // factor
        m = (i0 + n - 1) // factor - j0 + 1
        aloc = np.where(ok & stable[sl], aidx - j0, -1)
        min_anchor = samples(params.anchors.min_samples_per_bin)
        anchors, _ = bin_mean(aloc, sign * acc_pitch_deg[sl], m, min_anchor)
        dem_grade = np.full(m, np.nan)
        if cache is not None:
            dem_grade_full = cache.grade(network, mp.segment_index)
            hi = min(j0 + m, dem_grade_full.size)
            dem_grade[: hi - j0] = dem_grade_full[j0:hi]
        pp = PassProduct(
            trip_id=trip_id,
            source_id=source_id,
            segment_id=seg.segment_id,
            direction=int(mp.direction),
            profile_i0=i0,
            gyro_deg=gyro.astype(np.float32),
            time_s=tbin.astype(np.float32),
            indiv_deg=np.full(n, np.nan, dtype=np.float32),
            anchor_i0=j0,
            anchor_deg=anchors.astype(np.float32),
            dem_grade_deg=dem_grade.astype(np.float32),
            similarity=np.full(m, np.nan, dtype=np.float32),
            t_start_s=float(tt[0]),
            t_end_s=float(tt[-1]),
            profile_step_m=ps,
            anchor_step_m=asz,
            offset_deg=offset_deg,
            moving_time_s=None if mbin is None else mbin.astype(np.float32),
        )
        # similarity of the DEM grade with the gyro grade, drift-corrected against the
        # uncorrected anchors (var(P - Q) ignores the offset)
        base = drift_corrected_pass(
            gyro, i0, ps, mbin, pp.direction, anchors, j0, asz, seg.length_m, params
        )
        if base is not None and cache is not None:
            compared.append((pp, dem_grade, coarse_mean(base, i0, factor, j0, m)))
        if base is not None:
            # the drift fit is linear in the anchors and its robust weights see only residuals,
            # so against offset-corrected anchors it is this profile shifted by the offset
            pp.indiv_deg = (base - pp.direction * pp.offset_deg).astype(np.float32)
        out.append(pp)
    # the similarities of all the passes at once (the same windows as one by one)
    sims = similarities(
        [(dem, q) for _, dem, q in compared],
        asz,
        params.offset.d_sim_m,
        params.offset.min_similarity_coverage,
    )
    for (pp, _, _), sim in zip(compared, sims, strict=True):
        pp.similarity = sim.astype(np.float32)
    return out


def indiv_profile(p: PassProduct, params: EstimationParams) -> None:
    """Indiv-Prof (Sec. 4.1.2): set `p.indiv_deg`, the pass's gyro profile drift-corrected
    against its own anchors corrected by its `offset_deg` (NaN without usable anchors)."""
    seg_len = float(p.gyro_deg.size * p.profile_step_m)
    anchors = p.anchor_deg.astype(float) - p.direction * p.offset_deg  # offset in travel direction
    out = drift_corrected_pass(
        p.gyro_deg.astype(float),
        p.profile_i0,
        p.profile_step_m,
        p.moving_time_s,
        p.direction,
        anchors,
        p.anchor_i0,
        p.anchor_step_m,
        seg_len,
        params,
    )
    p.indiv_deg = (np.full(p.gyro_deg.size, np.nan) if out is None else out).astype(np.float32)


def paper_offsets_per_pass(passes: list[PassProduct], params: EstimationParams) -> None:
    """Eq. 8 with the trip's own similarity: each pass takes the offset of the nearest region
    (in time) among all of the trip's passes, and its Indiv-Prof is recomputed."""
    op = params.offset
    regions: list[tuple[float, float]] = []  # (time, offset)
    for p in passes:
        for a, b in high_similarity_regions(p.similarity, p.anchor_step_m, op):
            o = paper_offset(p.anchor_deg[a:b], p.dem_grade_deg[a:b], op.min_region_anchors)
            if o is not None:
                regions.append((0.5 * (p.t_start_s + p.t_end_s), o))
    if not regions:
        return
    times = np.array([r[0] for r in regions])
    vals = np.array([r[1] for r in regions])
    for p in passes:
        tm = 0.5 * (p.t_start_s + p.t_end_s)
        p.offset_deg = float(vals[int(np.argmin(np.abs(times - tm)))])
        indiv_profile(p, params)
