"""The per-trip stage: one trip in, its calibration, anchors, gyro profiles and offset out.

    trip -> timeline (Sec. 3.1.1) -> speed and OBD clock offset -> stationary periods,
    R_PC and gyro bias (3.1.2) -> pitch from gyro (Eq. 1) and accelerometer (Eq. 2-5)
    -> dive/squat model -> anchor snapshots (4.1.1) -> map matching -> per-pass gyro
    profiles and anchors on fixed segment grids -> offset from the DEM (4.2) -> Indiv-Prof
    (4.1.2 against the trip's own offset-corrected anchors).

`estimate_trip` never raises for bad data: a trip that cannot be used comes back with
status "rejected" and a reason a person can act on.
"""

from __future__ import annotations

import time
from collections.abc import Callable, MutableMapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from app.estimation.alignment import AlignmentError, align, find_stationary
from app.estimation.anchors import jerk, stable_mask
from app.estimation.drift import correct_profile
from app.estimation.grid import bin_mean, coarse_mean
from app.estimation.offset import (
    elevation_offset,
    high_similarity_regions,
    paper_offset,
    similarity,
)
from app.estimation.params import EstimationParams
from app.estimation.pitch import accel_pitch, gyro_pitch, roll_estimate, to_vehicle_frame
from app.estimation.preprocess import (
    build_timeline,
    estimate_obd_offset_from_gps,
    gps_speed,
    refine_offset_with_accelerometer,
    speed_on_timeline,
)
from app.estimation.products import PassProduct, TrackProfile, TripResult
from app.estimation.suspension import estimate_suspension
from app.estimation.track import TrackBins, track_bins
from app.trips.model import Trip

if TYPE_CHECKING:
    from app.elevation import Dem
    from app.roads import RoadNetwork


class TripDataError(ValueError):
    """The trip's data cannot support an estimate (e.g. no motion, no matched road)."""


@dataclass
class TripSignals:
    """Per-sample products on the uniform timeline, kept for diagnostics and baselines."""

    t_s: np.ndarray
    rate_hz: float
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    odometer_m: np.ndarray
    gyro_pitch_deg: np.ndarray
    acc_pitch_deg: np.ndarray
    stable: np.ndarray
    stationary: np.ndarray
    use: np.ndarray
    track_lon_deg: np.ndarray  # positions of the 2 m track bins
    track_lat_deg: np.ndarray
    extras: dict[str, Any] = field(default_factory=dict)


@dataclass
class DemSegmentCache:
    """DEM grade (Eq. 6) per segment on the anchor grid, computed once per segment."""

    dem: Dem
    window_m: float
    step_m: float
    grades: MutableMapping[str, np.ndarray] = field(default_factory=dict)

    def grade(self, network: RoadNetwork, seg_index: int) -> np.ndarray:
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


def _rejected(trip: Trip, reason: str, notes: list[str]) -> TripResult:
    return TripResult(
        trip_id=trip.trip_id,
        device_id=trip.device_id,
        vehicle_id=trip.vehicle_id,
        source_id=trip.source_id,
        status="rejected",
        reason=reason,
        notes=notes,
    )


def estimate_trip(
    trip: Trip,
    network: RoadNetwork | None = None,
    dem: Dem | None = None,
    params: EstimationParams | None = None,
    dem_cache: DemSegmentCache | None = None,
    keep_signals: bool = False,
) -> TripResult:
    """Run the per-trip stage. Returns a processed or a rejected `TripResult`."""
    params = params or EstimationParams()
    notes = list(trip.notes)
    try:
        result, sig = _process(trip, network, dem, params, dem_cache, notes, keep_signals)
    except (AlignmentError, TripDataError) as exc:
        return _rejected(trip, str(exc), notes)
    if keep_signals:
        result.signals = sig
    return result


def _speed(
    trip: Trip, t: np.ndarray, params: EstimationParams, notes: list[str]
) -> tuple[np.ndarray, str, float]:
    pp = params.preprocess
    use_obd = trip.obd_speed is not None and params.speed_source in ("auto", "obd")
    if params.speed_source == "obd" and trip.obd_speed is None:
        raise TripDataError("speed_source=obd but the trip has no obd_speed stream")
    g_t, g_v = gps_speed(trip.gps)
    if use_obd:
        assert trip.obd_speed is not None
        off, corr = estimate_obd_offset_from_gps(
            trip.obd_speed, trip.gps, pp.max_obd_clock_offset_s
        )
        if corr < 0.3:
            notes.append(f"OBD clock offset uncertain (correlation {corr:.2f}); assumed 0")
            off = 0.0
        v = speed_on_timeline(
            trip.obd_speed.t_s + off,
            trip.obd_speed.speed_mps,
            t,
            pp.speed_lowpass_cutoff_hz,
            pp.rate_hz,
        )
        return v, "obd", off
    if np.isfinite(trip.gps.speed_mps).mean() < 0.5:
        notes.append("GNSS speed missing: speed derived from positions")
    v = speed_on_timeline(g_t, g_v, t, pp.gps_speed_lowpass_cutoff_hz, pp.rate_hz)
    return v, "gps", 0.0


def _process(
    trip: Trip,
    network: RoadNetwork | None,
    dem: Dem | None,
    params: EstimationParams,
    dem_cache: DemSegmentCache | None,
    notes: list[str],
    keep_signals: bool = False,
) -> tuple[TripResult, TripSignals]:
    stage: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        stage[name] = stage.get(name, 0.0) + now - clock
        clock = now

    pp = params.preprocess
    tl = build_timeline(trip, pp)
    rate = tl.rate_hz
    t = tl.t_s
    lap("timeline")
    v, speed_source, obd_offset = _speed(trip, t, params, notes)
    if float(v.max(initial=0.0)) < 2.0:
        raise TripDataError("the vehicle never moves faster than 2 m/s: nothing to estimate")
    a = np.gradient(v, 1.0 / rate)
    stops = find_stationary(tl.acc, tl.gyro, v, rate, params.alignment)
    lap("speed")
    al = align(t, tl.acc, tl.gyro, v, a, rate, params.alignment, stops)
    lap("alignment")
    if speed_source == "obd":
        assert trip.obd_speed is not None
        fwd = tl.acc @ al.rotation[1]
        fine, corr = refine_offset_with_accelerometer(
            t,
            fwd,
            trip.obd_speed.t_s,
            trip.obd_speed.speed_mps,
            obd_offset,
            0.8,
            rate,
            pp.speed_lowpass_cutoff_hz,
        )
        if corr > 0.3 and abs(fine - obd_offset) <= 0.8:
            obd_offset = fine
            v = speed_on_timeline(
                trip.obd_speed.t_s + obd_offset,
                trip.obd_speed.speed_mps,
                t,
                pp.speed_lowpass_cutoff_hz,
                rate,
            )
            a = np.gradient(v, 1.0 / rate)
        lap("obd_offset")
    stationary = al.stationary_mask(t.size)
    sig = to_vehicle_frame(
        t, rate, tl.acc, tl.gyro, al.vehicle_gyro_bias(t), al.rotation, v, a, stationary
    )
    roll = roll_estimate(sig, params.pitch.roll_time_constant_s)
    theta_gyro = gyro_pitch(sig, roll)
    theta_acc = accel_pitch(sig)
    lap("pitch")
    susp = estimate_suspension(theta_gyro, a, stationary, rate, params.suspension, al.stops, v)
    if susp.k_deg_per_mps2 > 0 or susp.k_squat > 0:
        body = susp.pitch_deg(a, rate)
        theta_gyro = theta_gyro - body
        theta_acc = theta_acc - body
    lap("suspension")
    j = jerk(a, rate, params.anchors.jerk_cutoff_hz)
    stable = stable_mask(a, j, v, -sig.w[:, 2], params.anchors) & tl.valid
    odometer = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) / rate)))
    total_m = float(odometer[-1])
    use = tl.valid.copy()
    # the trim keeps a trip's ends out of what it contributes to road segments; a trip-only
    # profile (no map) is the user's own and keeps them
    if params.trim_m > 0 and network is not None:
        use &= (odometer >= params.trim_m) & (odometer <= total_m - params.trim_m)
    stop_odo = (
        np.array([odometer[(s0 + s1) // 2] for s0, s1 in al.stops]) if al.stops else np.zeros(0)
    )
    track = track_bins(
        t,
        odometer,
        theta_gyro,
        theta_acc,
        stable,
        use,
        stop_odo,
        params.drift,
        params.aggregation.profile_bin_m,
        params.anchors.bin_m,
        params.anchors.min_samples_per_bin,
    )
    lap("anchors")

    match = None
    if network is not None:
        from app.matching import match_trip

        g = trip.gps
        acc_m = g.accuracy_m if np.isfinite(g.accuracy_m).any() else None
        match = match_trip(
            network, g.t_s, g.lon_deg, g.lat_deg, t, odometer, params.matching, fix_accuracy_m=acc_m
        )
        lap("matching")
        if not match.passes:
            raise TripDataError("no part of the trip matches the road network")
    lon2, lat2 = _track_positions(trip, track, t, odometer, match, network)
    lap("positions")

    # Sec. 4.2 offset, per trip
    offset_deg, offset_method = _trip_offset(track, lon2, lat2, dem, params, notes)
    lap("offset")
    signals = TripSignals(
        t, rate, v, a, odometer, theta_gyro, theta_acc, stable, stationary, use, lon2, lat2
    )
    if keep_signals:
        signals.extras.update(
            {
                "roll_rad": roll,
                "suspension": susp,
                "alignment": al,
                "track": track,
                "match": match,
                "vehicle": sig,
                "gyro_vehicle_raw": tl.gyro @ al.rotation.T,
            }
        )

    passes: list[PassProduct] = []
    if match is not None and network is not None:
        cache = dem_cache
        if cache is None and dem is not None:
            cache = DemSegmentCache(dem, params.offset.dem_grade_window_m, params.anchors.bin_m)
        passes = _passes(trip, network, match, signals, cache, offset_deg, params)
        lap("passes")
        if offset_method == "paper" and cache is not None:
            _paper_offsets_per_pass(passes, params)
        if not passes:
            raise TripDataError("no matched pass long enough for a profile")

    track_profile = TrackProfile(
        step_m=track.step_m,
        distance_m=track.distance_m,
        grade_deg=track.with_offset(offset_deg),
        lon_deg=np.interp(track.distance_m, track.distance_2m, lon2),
        lat_deg=np.interp(track.distance_m, track.distance_2m, lat2),
        time_s=track.time_s,
    )
    result = TripResult(
        trip_id=trip.trip_id,
        device_id=trip.device_id,
        vehicle_id=trip.vehicle_id,
        source_id=trip.source_id,
        status="processed",
        speed_source=speed_source,
        offset_deg=offset_deg,
        offset_method=offset_method,
        suspension_k_deg_per_mps2=susp.k_deg_per_mps2,
        suspension_k_squat_deg_per_mps2=susp.k_squat,
        obd_clock_offset_s=obd_offset,
        calibration=al.report,
        passes=passes,
        track=track_profile,
        notes=notes,
        stage_seconds=stage,
    )
    return result, signals


def _track_positions(
    trip: Trip,
    track: TrackBins,
    t: np.ndarray,
    odometer: np.ndarray,
    match: Any,
    network: RoadNetwork | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Position of every 2 m track bin: on the matched road where matched, else from GNSS."""
    x2 = track.distance_2m
    i = np.clip(np.searchsorted(odometer, x2), 0, odometer.size - 1)
    t2 = t[i]
    g = trip.gps
    lon = np.interp(t2, g.t_s, g.lon_deg)
    lat = np.interp(t2, g.t_s, g.lat_deg)
    if match is not None and network is not None:
        seg = match.segment_index[i]
        on = seg >= 0
        if on.any():
            lo, la = network.lonlat_at(seg[on], match.distance_m[i[on]])
            lon[on], lat[on] = lo, la
    return lon, lat


def _trip_offset(
    track: TrackBins,
    lon2: np.ndarray,
    lat2: np.ndarray,
    dem: Dem | None,
    params: EstimationParams,
    notes: list[str],
) -> tuple[float, str]:
    op = params.offset
    if dem is None or op.method == "none":
        if dem is None and op.method != "none":
            notes.append("no DEM: anchors are not offset-corrected (Sec. 4.2)")
        return 0.0, "none"
    from app.elevation import grade_from_elevation

    x2 = track.distance_2m
    elev = dem.elevation_m(lon2, lat2)
    dem_grade = grade_from_elevation(x2, elev, op.dem_grade_window_m)
    sim = similarity(dem_grade, track.grade_deg_2m, track.anchor_step_m, op.d_sim_m)
    if op.method == "elevation":
        sim0 = np.nan_to_num(sim)
        weight = np.where(sim0 >= op.s_thresh, 1.0, np.maximum(op.min_weight, sim0))
        lat0 = float(np.nanmedian(lat2))
        xy = np.column_stack(
            [
                np.radians(lon2 - np.nanmedian(lon2)) * np.cos(np.radians(lat0)) * 6_371_000.0,
                np.radians(lat2 - lat0) * 6_371_000.0,
            ]
        )
        fit = elevation_offset(
            x2, track.grade_deg_2m, elev, weight, track.anchor_step_m, op, xy_m=xy
        )
        if fit is not None:
            return fit.offset_deg, "elevation"
        notes.append("elevation offset fit not possible (too little usable road); using Eq. 8")
    regions = high_similarity_regions(sim, track.anchor_step_m, op)
    offs = [paper_offset(track.anchor_deg[a:b], dem_grade[a:b]) for a, b in regions]
    good = [(o, b - a) for o, (a, b) in zip(offs, regions, strict=True) if o is not None]
    if not good:
        notes.append("no high-similarity region between DEM and gyroscope: no offset correction")
        return 0.0, "none"
    o = float(np.average([g[0] for g in good], weights=[g[1] for g in good]))
    return o, "paper"


def _paper_offsets_per_pass(passes: list[PassProduct], params: EstimationParams) -> None:
    """Eq. 8 with the trip's own similarity: each pass takes the offset of the nearest region
    (in time) among all of the trip's passes."""
    regions: list[tuple[float, float]] = []  # (time, offset)
    for p in passes:
        reg = high_similarity_regions(p.similarity, p.anchor_step_m, params.offset)
        for a, b in reg:
            o = paper_offset(p.anchor_deg[a:b], p.dem_grade_deg[a:b])
            if o is not None:
                regions.append((0.5 * (p.t_start_s + p.t_end_s), o))
    if not regions:
        return
    times = np.array([r[0] for r in regions])
    vals = np.array([r[1] for r in regions])
    for p in passes:
        tm = 0.5 * (p.t_start_s + p.t_end_s)
        p.offset_deg = float(vals[int(np.argmin(np.abs(times - tm)))])
        _indiv(p, params)


def _indiv(p: PassProduct, params: EstimationParams, length_m: float | None = None) -> None:
    """Indiv-Prof: drift-correct the pass's gyro profile against its own corrected anchors."""
    factor = round(p.anchor_step_m / p.profile_step_m)
    x = (p.profile_i0 + np.arange(p.gyro_deg.size) + 0.5) * p.profile_step_m
    xa = (p.anchor_i0 + np.arange(p.anchor_deg.size) + 0.5) * p.anchor_step_m
    g2 = coarse_mean(p.gyro_deg, p.profile_i0, factor, p.anchor_i0, p.anchor_deg.size)
    seg_len = length_m if length_m is not None else float(x[-1] - x[0] + p.profile_step_m)
    anchors = p.anchor_deg.astype(float) - p.direction * p.offset_deg  # offset in travel direction
    out = correct_profile(p.gyro_deg.astype(float), x, anchors, xa, g2, seg_len, params.drift)
    p.indiv_deg = (np.full(p.gyro_deg.size, np.nan) if out is None else out).astype(np.float32)


def _passes(
    trip: Trip,
    network: RoadNetwork,
    match: Any,
    sig: TripSignals,
    cache: DemSegmentCache | None,
    offset_deg: float,
    params: EstimationParams,
) -> list[PassProduct]:
    ps = params.aggregation.profile_bin_m
    asz = params.anchors.bin_m
    factor = round(asz / ps)
    out: list[PassProduct] = []
    for mp in match.passes:
        sl = slice(mp.start, mp.stop)
        use = sig.use[sl]
        if use.sum() < 10:
            continue
        seg = network.segments[mp.segment_index]
        d = match.distance_m[sl]
        sign = float(mp.direction)
        ok = use & np.isfinite(d)
        if not ok.any():
            continue
        pidx = np.floor(np.clip(d, 0.0, seg.length_m - 1e-6) / ps).astype(np.int64)
        i0 = int(pidx[ok].min())
        n = int(pidx[ok].max()) - i0 + 1
        if n * ps < params.matching.min_pass_m:
            continue
        loc = np.where(ok, pidx - i0, -1)
        gyro, _ = bin_mean(loc, sign * sig.gyro_pitch_deg[sl], n)
        tt = sig.t_s[sl]
        tbin, _ = bin_mean(loc, tt - tt[0], n)
        aidx = np.floor(np.clip(d, 0.0, seg.length_m - 1e-6) / asz).astype(np.int64)
        j0 = i0 // factor
        m = (i0 + n - 1) // factor - j0 + 1
        aloc = np.where(ok & sig.stable[sl], aidx - j0, -1)
        anchors, _ = bin_mean(
            aloc, sign * sig.acc_pitch_deg[sl], m, params.anchors.min_samples_per_bin
        )
        # a pass must be drift-correctable: the gyro's level is arbitrary
        if cache is not None:
            dem_grade_full = cache.grade(network, mp.segment_index)
            dem_grade = np.full(m, np.nan)
            hi = min(j0 + m, dem_grade_full.size)
            dem_grade[: hi - j0] = dem_grade_full[j0:hi]
        else:
            dem_grade = np.full(m, np.nan)
        g2 = coarse_mean(gyro, i0, factor, j0, m)
        pp = PassProduct(
            trip_id=trip.trip_id,
            source_id=trip.source_id,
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
        )
        # similarity of the DEM grade with the gyro grade, drift-corrected against the
        # uncorrected anchors (var(P - Q) ignores the offset)
        base = correct_profile(
            gyro,
            (i0 + np.arange(n) + 0.5) * ps,
            anchors,
            (j0 + np.arange(m) + 0.5) * asz,
            g2,
            seg.length_m,
            params.drift,
        )
        if base is not None and cache is not None:
            q = coarse_mean(base, i0, factor, j0, m)
            pp.similarity = similarity(dem_grade, q, asz, params.offset.d_sim_m).astype(np.float32)
        if base is not None:
            # the drift fit is linear in the anchors and its robust weights see only residuals,
            # so against offset-corrected anchors it is this profile shifted by the offset
            pp.indiv_deg = (base - pp.direction * pp.offset_deg).astype(np.float32)
        out.append(pp)
    return out


ProgressFn = Callable[[str], None]
