"""The per-trip stage: one trip in, its calibration, anchors, gyro profiles and offset out.

The stage is the sequence of named steps in `PIPELINE`, each a function
``step(state: TripState) -> TripState`` that reads what earlier steps put into the state and
sets its own products (its docstring says which, with units, shapes and the paper's section):

    resample -> measure_speed -> find_stops -> align_phone -> refine_obd_clock
    -> vehicle_pitch -> remove_suspension -> find_anchors -> profile_track -> match_roads
    -> locate_track -> fit_offset -> cut_passes -> level_passes

To add a step: write ``def my_step(s: TripState) -> TripState`` here (or in its own module),
declare the fields it sets on `TripState` (``field(init=False)``: reading one before its step
ran is an AttributeError), put its thresholds in a parameter dataclass of
`app.estimation.params`, and insert it into `PIPELINE` where its inputs exist. A step that
cannot use the trip raises `TripDataError` (or `AlignmentError`) with a reason a person can
act on; `estimate_trip` turns that into a rejected `TripResult`. Each step's run time is
reported in `TripResult.stage_seconds` under its name.

`estimate_trip` never raises for bad data: a trip that cannot be used comes back with
status "rejected" and a reason a person can act on.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from app.estimation.alignment import Alignment, AlignmentError, align, find_stationary
from app.estimation.anchors import jerk, stable_mask
from app.estimation.height import (
    LevelFit,
    corrected_barometer_height,
    fit_level,
    pass_level_deg,
    slip_shrunk_level_deg,
)
from app.estimation.offset import dem_along_track, dem_weight, trip_offset
from app.estimation.params import EstimationParams
from app.estimation.passes import DemSegmentCache, paper_offsets_per_pass, pass_products
from app.estimation.pitch import (
    VehicleSignals,
    accel_pitch,
    fused_acceleration,
    gyro_pitch,
    roll_estimate,
    to_vehicle_frame,
)
from app.estimation.preprocess import (
    Timeline,
    build_timeline,
    estimate_obd_offset_from_gps,
    gps_speed,
    refine_offset_with_accelerometer,
    speed_on_timeline,
)
from app.estimation.products import PassProduct, TrackProfile, TripResult
from app.estimation.suspension import SuspensionFit, estimate_suspension
from app.estimation.track import TrackBins, moving_clock, supported_span, track_bins
from app.geodesy import TrackPlane
from app.matching import MatchResult, match_trip
from app.trips.model import Trip

if TYPE_CHECKING:
    from app.elevation import Dem
    from app.roads import RoadNetwork

__all__ = [
    "PIPELINE",
    "DemSegmentCache",
    "Step",
    "TripDataError",
    "TripSignals",
    "TripState",
    "estimate_trip",
    "run_steps",
]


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


@dataclass(eq=False, repr=False)
class TripState:
    """What the steps share: the inputs, then every step's products.

    Per-sample arrays are (n,) on the uniform timeline (`timeline.t_s`); the track's arrays
    are per bin of its anchor grid (m bins of `anchors.bin_m` along the odometer).
    """

    trip: Trip
    params: EstimationParams
    network: RoadNetwork | None = None
    dem: Dem | None = None
    dem_cache: DemSegmentCache | None = None
    notes: list[str] = field(default_factory=list)
    stage_seconds: dict[str, float] = field(default_factory=dict)
    # `build_timeline(trip, params.preprocess)` computed elsewhere, or None (estimate_trip)
    given_timeline: Timeline | None = None
    # resample
    timeline: Timeline = field(init=False)
    # measure_speed (speed and acceleration updated by refine_obd_clock)
    speed_mps: np.ndarray = field(init=False)
    accel_mps2: np.ndarray = field(init=False)
    speed_source: str = field(init=False)  # "obd" or "gps"
    obd_clock_offset_s: float = field(init=False)  # added to the OBD time stamps
    # find_stops
    stops: list[tuple[int, int]] = field(init=False)  # stationary sample ranges
    # align_phone
    alignment: Alignment = field(init=False)
    stationary: np.ndarray = field(init=False)  # (n,) bool, inside a stop
    # the moving clock's knots (time since the first sample, moving time), (k,) s each
    moving_clock: tuple[np.ndarray, np.ndarray] = field(init=False)
    # vehicle_pitch (both pitches without the body's dive and squat after remove_suspension)
    vehicle: VehicleSignals = field(init=False)
    roll_rad: np.ndarray = field(init=False)
    gyro_pitch_deg: np.ndarray = field(init=False)
    acc_pitch_deg: np.ndarray = field(init=False)
    # remove_suspension
    suspension: SuspensionFit = field(init=False)
    # find_anchors
    stable: np.ndarray = field(init=False)  # (n,) bool, an anchor sample
    odometer_m: np.ndarray = field(init=False)  # (n,) distance travelled
    use: np.ndarray = field(init=False)  # (n,) bool, may contribute to road segments
    # profile_track
    track: TrackBins = field(init=False)
    # match_roads (None without a road network)
    match: MatchResult | None = field(init=False)
    # locate_track
    track_lon_deg: np.ndarray = field(init=False)  # (m,) per anchor-grid bin
    track_lat_deg: np.ndarray = field(init=False)
    # fit_offset
    offset_deg: float = field(init=False)  # Sec. 4.2, in the trip's direction of travel
    offset_method: str = field(init=False)
    level: LevelFit | None = field(init=False)  # the joint height fit, None when not run
    # cut_passes (empty without a road network)
    passes: list[PassProduct] = field(init=False)

    def __repr__(self) -> str:
        return f"TripState(trip_id={self.trip.trip_id!r})"


Step = Callable[[TripState], TripState]


def resample(s: TripState) -> TripState:
    """Sec. 3.1.1: accelerometer and gyroscope on one uniform timeline.

    Sets `timeline`: t_s (n,) s at `preprocess.rate_hz`; acc (n, 3) m/s^2 and gyro (n, 3)
    rad/s in phone axes, low-passed at `preprocess.lowpass_cutoff_hz` (zero phase); valid (n,)
    False inside raw-stream gaps longer than `preprocess.max_gap_s`.
    """
    if s.given_timeline is not None:
        s.timeline = s.given_timeline
    else:
        s.timeline = build_timeline(s.trip, s.params.preprocess)
    return s


def measure_speed(s: TripState) -> TripState:
    """Sec. 3.1.1: the vehicle's speed and acceleration on the timeline.

    OBD-II when the trip has it and `speed_source` allows it, its clock shifted by the coarse
    offset against GNSS speed (0 with a note when the correlation peak is below
    `preprocess.obd_clock_min_correlation`), smoothed at `speed_lowpass_cutoff_hz`; else GNSS
    speed smoothed at `gps_speed_lowpass_cutoff_hz`.

    Sets `speed_mps` (n,), `accel_mps2` (n,) m/s^2 (its derivative), `speed_source`,
    `obd_clock_offset_s`. Rejects a trip that never moves faster than `min_top_speed_mps`.
    """
    p, pp, trip, t = s.params, s.params.preprocess, s.trip, s.timeline.t_s
    if p.speed_source == "obd" and trip.obd_speed is None:
        raise TripDataError("speed_source=obd but the trip has no obd_speed stream")
    g_t, g_v = gps_speed(trip.gps, pp)
    if trip.obd_speed is not None and p.speed_source in ("auto", "obd"):
        off, corr = estimate_obd_offset_from_gps(trip.obd_speed, g_t, g_v, pp)
        if corr < pp.obd_clock_min_correlation:
            s.notes.append(f"OBD clock offset uncertain (correlation {corr:.2f}); assumed 0")
            off = 0.0
        v = speed_on_timeline(
            trip.obd_speed.t_s + off,
            trip.obd_speed.speed_mps,
            t,
            pp.speed_lowpass_cutoff_hz,
            pp.rate_hz,
        )
        s.speed_source, s.obd_clock_offset_s = "obd", off
    else:
        if np.isfinite(trip.gps.speed_mps).mean() < pp.min_doppler_fraction:
            s.notes.append("GNSS speed missing: speed derived from positions")
        v = speed_on_timeline(g_t, g_v, t, pp.gps_speed_lowpass_cutoff_hz, pp.rate_hz)
        s.speed_source, s.obd_clock_offset_s = "gps", 0.0
    if float(v.max(initial=0.0)) < pp.min_top_speed_mps:
        raise TripDataError(
            f"the vehicle never moves faster than {pp.min_top_speed_mps:g} m/s: nothing to estimate"
        )
    s.speed_mps = v
    s.accel_mps2 = np.gradient(v, 1.0 / s.timeline.rate_hz)
    return s


def find_stops(s: TripState) -> TripState:
    """Sec. 3.1.2: stationary periods (small accelerometer and gyroscope spread, speed below
    `alignment.stationary_speed_mps`), at least `alignment.min_stationary_s` long.

    Sets `stops`: (start, stop) sample index ranges.
    """
    tl = s.timeline
    s.stops = find_stationary(tl.acc, tl.gyro, s.speed_mps, tl.rate_hz, s.params.alignment)
    return s


def align_phone(s: TripState) -> TripState:
    """Sec. 3.1.2: the phone-to-vehicle rotation R_PC and the gyroscope bias at every stop.

    z_u from the reference stop, y_u from all straight accelerations and brakings. Sets
    `alignment` (rotation (3, 3), biases, calibration report), `stationary` (n,) bool and
    `moving_clock` (ours: the knots of the clock that stands still at the stops, where the
    gyro rate is zeroed and no drift gathers; `track.moving_clock`). Rejects (AlignmentError)
    a trip without a straight acceleration.
    """
    tl = s.timeline
    s.alignment = align(
        tl.t_s,
        tl.acc,
        tl.gyro,
        s.speed_mps,
        s.accel_mps2,
        tl.rate_hz,
        replace(
            s.params.alignment,
            min_forward_samples=tl.samples(s.params.alignment.min_forward_samples),
        ),
        s.stops,
    )
    s.stationary = s.alignment.stationary_mask(tl.t_s.size)
    s.moving_clock = moving_clock(s.alignment.stops, tl.t_s.size, tl.rate_hz)
    return s


def refine_obd_clock(s: TripState) -> TripState:
    """Sec. 3.1.1 (trace synchronisation): the fine OBD clock offset, from OBD acceleration
    against the accelerometer's forward component (y_u), both high-passed so the grade drops
    out; OBD-II speed only.

    Accepted when the correlation peak exceeds `preprocess.obd_clock_min_correlation` and the
    change is within `obd_clock_refine_s`: then `obd_clock_offset_s`, `speed_mps` and
    `accel_mps2` are updated. The offset absorbs the OBD latency too.
    """
    obd = s.trip.obd_speed
    if s.speed_source != "obd" or obd is None:
        return s
    pp, tl = s.params.preprocess, s.timeline
    forward = tl.acc @ s.alignment.rotation[1]
    fine, corr = refine_offset_with_accelerometer(
        tl.t_s, forward, obd.t_s, obd.speed_mps, s.obd_clock_offset_s, tl.rate_hz, pp
    )
    if (
        corr > pp.obd_clock_min_correlation
        and abs(fine - s.obd_clock_offset_s) <= pp.obd_clock_refine_s
    ):
        s.obd_clock_offset_s = fine
        s.speed_mps = speed_on_timeline(
            obd.t_s + fine, obd.speed_mps, tl.t_s, pp.speed_lowpass_cutoff_hz, tl.rate_hz
        )
        s.accel_mps2 = np.gradient(s.speed_mps, 1.0 / tl.rate_hz)
    return s


def vehicle_pitch(s: TripState) -> TripState:
    """Sec. 3.2: the signals in the vehicle frame and the vehicle's pitch two ways.

    Specific force and bias-corrected rate rotated by R_PC (rate zeroed while stationary);
    body roll R from a complementary filter (`pitch.roll_time_constant_s`); pitch from the
    gyroscope, Eq. 1 with roll coupling (dP/dt = w_x cos R + w_z sin R, arbitrary level), and
    from the accelerometer, Eq. 2-5. With `pitch.accel_fusion_cutoff_hz` > 0 (not in the
    paper) `accel_mps2` becomes the accelerometer's forward force less gravity along the gyro
    pitch above that frequency, the speed's derivative below (`pitch.fused_acceleration`): the
    later steps (dive and squat, anchor selection) see the car's real stops and starts, not
    GNSS speed's smoothed ones. Sets `vehicle`, `roll_rad` (n,), `gyro_pitch_deg` (n,),
    `acc_pitch_deg` (n,), updates `accel_mps2`.
    """
    tl, al = s.timeline, s.alignment
    s.vehicle = to_vehicle_frame(
        tl.t_s,
        tl.rate_hz,
        tl.acc,
        tl.gyro,
        al.vehicle_gyro_bias(tl.t_s),
        al.rotation,
        s.speed_mps,
        s.accel_mps2,
        s.stationary,
    )
    pp = s.params.pitch
    s.roll_rad = roll_estimate(
        s.vehicle, pp.roll_time_constant_s, pp.roll_speed_sigma_mps, pp.roll_acc_sigma_deg
    )
    s.gyro_pitch_deg = gyro_pitch(s.vehicle, s.roll_rad)
    if pp.accel_fusion_cutoff_hz > 0:
        fused = fused_acceleration(
            s.vehicle, s.gyro_pitch_deg, pp.accel_fusion_cutoff_hz, pp.accel_fusion_lowpass_hz
        )
        s.accel_mps2 = fused
        if pp.accel_fusion_scope == "all":
            s.vehicle.accel_mps2 = fused
    s.acc_pitch_deg = accel_pitch(s.vehicle)
    return s


def remove_suspension(s: TripState) -> TripState:
    """Dive and squat (ours; Sec. 4.1.1 and 4.2 name the effect): body pitch = road grade +
    F(k a), F the suspension's damped pitch mode, fitted per trip where the car arrives at
    and leaves its stops (`app.estimation.suspension`), and subtracted from both pitches.

    Sets `suspension` (k in deg per m/s^2, mode); updates `gyro_pitch_deg`, `acc_pitch_deg`.
    """
    tl = s.timeline
    s.suspension = estimate_suspension(
        s.gyro_pitch_deg,
        s.accel_mps2,
        s.stationary,
        tl.rate_hz,
        s.params.suspension,
        s.alignment.stops,
        s.speed_mps,
    )
    if s.suspension.k_deg_per_mps2 > 0 or s.suspension.k_squat > 0:
        body = s.suspension.pitch_deg(s.accel_mps2, tl.rate_hz)
        s.gyro_pitch_deg = s.gyro_pitch_deg - body
        s.acc_pitch_deg = s.acc_pitch_deg - body
    return s


def find_anchors(s: TripState) -> TripState:
    """Sec. 4.1.1: the samples of stable driving whose accelerometer pitch is an anchor
    snapshot (|a| < `anchors.acc_thresh_mps2`, |jerk| < `anchors.jerk_thresh_mps3`).

    Sets `stable` (n,) bool, `odometer_m` (n,) m (integrated speed) and `use` (n,) bool: valid
    samples the data supports (`track.supported_span`: not while the phone is handled, nor
    while the car creeps at the start and end), without the trip's first and last `trim_m`
    when there is a road network (they never contribute to road segments; a trip-only profile
    is the user's own and keeps them). Rejects a trip whose supported stretch is shorter than
    `ends.min_supported_m`.
    """
    p, tl, a = s.params, s.timeline, s.accel_mps2
    j = jerk(a, tl.rate_hz, p.anchors.jerk_cutoff_hz)
    s.stable = stable_mask(a, j, s.speed_mps, -s.vehicle.w[:, 2], p.anchors) & tl.valid
    v = s.speed_mps
    s.odometer_m = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) / tl.rate_hz)))
    total_m = float(s.odometer_m[-1])
    s.use = tl.valid.copy()
    i0, i1, handled = supported_span(s.speed_mps, s.vehicle.w[:, :2], tl.rate_hz, p.ends)
    if handled:
        s.notes.append(
            f"the phone was handled {handled} time(s): the profile covers the "
            f"{s.odometer_m[max(i1 - 1, i0)] - s.odometer_m[i0]:.0f} m between"
        )
    if s.odometer_m[max(i1 - 1, i0)] - s.odometer_m[i0] < p.ends.min_supported_m:
        raise TripDataError(
            "the phone was moved in the vehicle all along (or the car never drove steadily): "
            f"no {p.ends.min_supported_m:g} m of road the data supports"
        )
    s.use[:i0] = False
    s.use[i1:] = False
    if p.trim_m > 0 and s.network is not None:
        s.use &= (s.odometer_m >= p.trim_m) & (s.odometer_m <= total_m - p.trim_m)
    return s


def profile_track(s: TripState) -> TripState:
    """Sec. 4.1.2 along the trip's own path: gyro pitch and anchors binned on the odometer
    (`aggregation.profile_bin_m`, `anchors.bin_m`) and drift-corrected piece by piece, the
    pieces cut at the stops (`app.estimation.track`). Sets `track`.
    """
    p, odo = s.params, s.odometer_m
    stop_odo = (
        np.array([odo[(a + b) // 2] for a, b in s.alignment.stops])
        if s.alignment.stops
        else np.zeros(0)
    )
    s.track = track_bins(
        s.timeline.t_s,
        odo,
        s.gyro_pitch_deg,
        s.acc_pitch_deg,
        s.stable,
        s.use,
        stop_odo,
        p.drift,
        p.aggregation.profile_bin_m,
        p.anchors.bin_m,
        s.timeline.samples(p.anchors.min_samples_per_bin),
        s.moving_clock,
    )
    return s


def match_roads(s: TripState) -> TripState:
    """Map matching (the paper used Google's API): HMM on the directed segment graph, refined
    per IMU sample by the odometer (`app.matching`). Sets `match` (per sample: segment,
    direction, distance along it), None without a road network. Rejects a trip of which no
    part matches.
    """
    if s.network is None:
        s.match = None
        return s
    g = s.trip.gps
    acc_m = g.accuracy_m if np.isfinite(g.accuracy_m).any() else None
    course = g.bearing_deg if np.isfinite(g.bearing_deg).any() else None
    s.match = match_trip(
        s.network,
        g.t_s,
        g.lon_deg,
        g.lat_deg,
        s.timeline.t_s,
        s.odometer_m,
        s.params.matching,
        fix_accuracy_m=acc_m,
        fix_course_deg=course,
    )
    if not s.match.passes:
        raise TripDataError("no part of the trip matches the road network")
    return s


def locate_track(s: TripState) -> TripState:
    """Position of every anchor-grid bin of the track: on the matched road where matched,
    else interpolated between GNSS fixes. Sets `track_lon_deg`, `track_lat_deg` (m,) deg.
    """
    odo = s.odometer_m
    i = np.clip(np.searchsorted(odo, s.track.distance_2m), 0, odo.size - 1)
    t2 = s.timeline.t_s[i]
    g = s.trip.gps
    lon = np.interp(t2, g.t_s, g.lon_deg)
    lat = np.interp(t2, g.t_s, g.lat_deg)
    if s.match is not None and s.network is not None:
        seg = s.match.segment_index[i]
        on = seg >= 0
        if on.any():
            lon[on], lat[on] = s.network.lonlat_at(seg[on], s.match.distance_m[i[on]])
    s.track_lon_deg, s.track_lat_deg = lon, lat
    return s


def fit_offset(s: TripState) -> TripState:
    """Sec. 4.2, extended: the trip's one offset (and its profile's long-wavelength drift) from
    every height source the trip has (`app.estimation.height`): barometer, GNSS altitude and
    the DEM, each weighted by its error model, with loop closures. A trip whose only source is
    the DEM keeps the paper's DEM offset (`offset.method`: "elevation" fits the integrated
    grade against the DEM's elevation, "paper" is Eq. 8, "none").

    Sets `offset_deg` (deg, direction of travel), `offset_method` ("heights" for the joint
    fit) and `level` (the joint fit's report, None when it did not run); 0 and "none" without
    any source (noted).
    """
    p = s.params
    s.level = None
    if p.height.enabled and p.offset.method == "elevation":
        s.level = _joint_level(s)
    if s.level is None:
        s.offset_deg, s.offset_method = trip_offset(
            s.track, s.track_lon_deg, s.track_lat_deg, s.dem, p.offset, s.notes
        )
        return s
    s.offset_deg, s.offset_method = s.level.offset_deg, "heights"
    s.notes.append(
        f"level from {s.level.carried_by}: offset {s.level.offset_deg:+.2f} "
        f"+- {s.level.offset_se_deg:.2f} deg"
    )
    return s


def _joint_level(s: TripState) -> LevelFit | None:
    track, op = s.track, s.params.offset
    lon, lat = s.track_lon_deg, s.track_lat_deg
    xy = np.column_stack(TrackPlane.around(lon, lat).to_xy(lon, lat))
    elev = weight = None
    if s.dem is not None:
        elev, _, sim = dem_along_track(track, lon, lat, s.dem, op)
        weight = dem_weight(sim, op)
    return fit_level(
        track.distance_2m,
        track.grade_deg_2m,
        track.anchor_step_m,
        s.timeline.t_s,
        s.odometer_m,
        s.speed_mps,
        s.params.height,
        gps=s.trip.gps,
        barometer=s.trip.barometer,
        dem_elevation_m=elev,
        dem_weight=weight,
        xy_m=xy,
        offset_params=op,
    )


def cut_passes(s: TripState) -> TripState:
    """Sec. 4.1-4.2 per road segment: one `PassProduct` per matched traversal (gyro profile on
    the 20 cm grid, its moving time, anchors and DEM grade on the 2 m grid, similarity,
    Indiv-Prof against the pass's own anchors corrected by the offset, the drift linear in
    moving time between Eq. 7's knots with `drift.pass_clock` = "moving_time"; with
    `offset.method` "paper" each pass takes Eq. 8's offset of the nearest region). Sets
    `passes`, empty without a road network.
    Rejects a trip whose matched passes are all too short.
    """
    if s.match is None or s.network is None:
        s.passes = []
        return s
    cache = s.dem_cache
    if cache is None and s.dem is not None:
        cache = DemSegmentCache.for_params(s.dem, s.params)
    s.passes = pass_products(
        s.trip.trip_id,
        s.trip.source_id,
        s.network,
        s.match,
        s.timeline.t_s,
        s.use,
        s.stable,
        s.gyro_pitch_deg,
        s.acc_pitch_deg,
        cache,
        s.offset_deg,
        s.params,
        np.interp(s.timeline.t_s - s.timeline.t_s[0], *s.moving_clock),
        s.timeline.samples,
    )
    if s.offset_method == "paper" and cache is not None:
        paper_offsets_per_pass(s.passes, s.params)
    if not s.passes:
        raise TripDataError("no matched pass long enough for a profile")
    return s


def level_passes(s: TripState) -> TripState:
    """Each pass's own level from the barometer (not in the paper): a pass's profile is
    drift-corrected against its own anchors, which leave its level off by a few tenths of a
    degree; the barometer measures the height the pass climbs to centimetres
    (`height.pass_level_deg`, the trip fit's weather and cabin terms removed first).

    Updates each pass's `indiv_deg` (its single-trip profile); the anchors keep the trip's one
    offset, which the cross-trip stage weighs trips on (per-pass levels there made the
    aggregate noisier: paper s1 Agg AE90 0.060 -> 0.069). No-op without a barometer or the
    joint level fit.
    """
    baro = s.trip.barometer
    if (
        not s.params.height.pass_levels
        or s.level is None
        or baro is None
        or "barometer" not in s.level.sources
        or not s.passes
    ):
        return s
    hp = s.params.height
    tb, hb = corrected_barometer_height(baro, s.timeline.t_s, s.speed_mps, s.level)
    for p in s.passes:
        travel = p.direction * p.indiv_deg.astype(float)
        fit = pass_level_deg(
            travel, p.time_s.astype(float) + p.t_start_s, p.profile_step_m, tb, hb, hp
        )
        if fit is None:
            continue
        delta = slip_shrunk_level_deg(fit[0], fit[1], hp)
        p.indiv_deg = (p.indiv_deg - p.direction * delta).astype(np.float32)
    return s


PIPELINE: tuple[Step, ...] = (
    resample,
    measure_speed,
    find_stops,
    align_phone,
    refine_obd_clock,
    vehicle_pitch,
    remove_suspension,
    find_anchors,
    profile_track,
    match_roads,
    locate_track,
    fit_offset,
    cut_passes,
    level_passes,
)


def run_steps(state: TripState, steps: Sequence[Step] = PIPELINE) -> TripState:
    """Run `steps` in order on `state`, adding each one's run time to `state.stage_seconds`
    under its name. A step's TripDataError or AlignmentError propagates."""
    for step in steps:
        start = time.perf_counter()
        state = step(state)
        name = getattr(step, "__name__", type(step).__name__)
        state.stage_seconds[name] = state.stage_seconds.get(name, 0.0) + time.perf_counter() - start
    return state


def estimate_trip(
    trip: Trip,
    network: RoadNetwork | None = None,
    dem: Dem | None = None,
    params: EstimationParams | None = None,
    dem_cache: DemSegmentCache | None = None,
    keep_signals: bool = False,
    timeline: Timeline | None = None,
) -> TripResult:
    """Run the per-trip stage (`PIPELINE`). Returns a processed or a rejected `TripResult`.

    Parameters
    ----------
    network : road network to match against; None gives the trip-only profile (`track`).
    dem : DEM for the offset (Sec. 4.2) and the passes' DEM grade; None: no offset.
    dem_cache : DEM grades per segment shared across trips (see `DemSegmentCache.for_params`).
    keep_signals : attach the per-sample `TripSignals` as `TripResult.signals`.
    timeline : ``build_timeline(trip, params.preprocess)`` computed elsewhere (by the CLI's
        trip reader process, beside this one's work), the `resample` step's product.
    """
    state = TripState(trip, params or EstimationParams(), network, dem, dem_cache, list(trip.notes))
    state.given_timeline = timeline
    try:
        run_steps(state)
    except (AlignmentError, TripDataError) as exc:
        return TripResult(
            trip_id=trip.trip_id,
            device_id=trip.device_id,
            vehicle_id=trip.vehicle_id,
            source_id=trip.source_id,
            status="rejected",
            reason=str(exc),
            notes=state.notes,
        )
    result = _processed(state)
    if keep_signals:
        result.signals = _signals(state)
    return result


def _processed(s: TripState) -> TripResult:
    track = s.track
    profile = TrackProfile(
        step_m=track.step_m,
        distance_m=track.distance_m,
        grade_deg=track.with_offset(s.offset_deg)
        - (0.0 if s.level is None else s.level.drift_at(track.distance_m)),
        lon_deg=np.interp(track.distance_m, track.distance_2m, s.track_lon_deg),
        lat_deg=np.interp(track.distance_m, track.distance_2m, s.track_lat_deg),
        time_s=track.time_s,
    )
    return TripResult(
        trip_id=s.trip.trip_id,
        device_id=s.trip.device_id,
        vehicle_id=s.trip.vehicle_id,
        source_id=s.trip.source_id,
        status="processed",
        speed_source=s.speed_source,
        offset_deg=s.offset_deg,
        offset_method=s.offset_method,
        offset_se_deg=None if s.level is None else s.level.offset_se_deg,
        level_sources={}
        if s.level is None
        else {k: v.as_dict() for k, v in s.level.sources.items()},
        suspension_k_deg_per_mps2=s.suspension.k_deg_per_mps2,
        suspension_k_squat_deg_per_mps2=s.suspension.k_squat,
        obd_clock_offset_s=s.obd_clock_offset_s,
        calibration=s.alignment.report,
        passes=s.passes,
        track=profile,
        notes=s.notes,
        stage_seconds=s.stage_seconds,
    )


def _signals(s: TripState) -> TripSignals:
    signals = TripSignals(
        s.timeline.t_s,
        s.timeline.rate_hz,
        s.speed_mps,
        s.accel_mps2,
        s.odometer_m,
        s.gyro_pitch_deg,
        s.acc_pitch_deg,
        s.stable,
        s.stationary,
        s.use,
        s.track_lon_deg,
        s.track_lat_deg,
    )
    signals.extras.update(
        {
            "roll_rad": s.roll_rad,
            "suspension": s.suspension,
            "alignment": s.alignment,
            "track": s.track,
            "match": s.match,
            "vehicle": s.vehicle,
            "gyro_vehicle_raw": s.timeline.gyro @ s.alignment.rotation.T,
        }
    )
    return signals
