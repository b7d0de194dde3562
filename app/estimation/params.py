"""Every threshold of the method as a named parameter with the paper's default.

A value that decides which data a step uses, or whether its result is accepted, is a field
here with a unit in its name; the defaults are the values every figure in docs/evaluation.md
was produced with. What stays in the modules is numerics (filter padding, epsilons, the
grids a fast filter runs on) and textbook constants (the MAD's 1.4826, Tukey's 4.685).

The numeric core receives these plain dataclasses; the CLI and the service build them from
command-line options, a TOML/JSON config file or settings (see
`app.estimation.config.load_params`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

from app.matching.params import MatchParams

OffsetMethod = Literal["elevation", "paper", "none"]
AggregationMethod = Literal["crh", "mean", "median", "gtm", "catd"]


@dataclass(frozen=True)
class PreprocessParams:
    """Sec. 3.1.1: resampling and filtering."""

    rate_hz: float = 200.0  # uniform timeline (the paper's sampling rate)
    lowpass_cutoff_hz: float = 4.0  # 2nd-order zero-phase Butterworth on accelerometer and gyro
    # the low-passed timeline is kept at this rate (every rate_hz / estimation_rate_hz-th
    # sample; a whole divisor of rate_hz): the signal has nothing left above a few Hz, so every
    # later step runs on a quarter of the samples. The parameters' sample counts
    # (`min_forward_samples`, `min_samples_per_bin`, `min_pass_samples`) are counted at rate_hz.
    estimation_rate_hz: float = 50.0
    speed_lowpass_cutoff_hz: float = 0.5  # OBD-II speed (10 Hz) before differentiation
    gps_speed_lowpass_cutoff_hz: float = 0.2  # GNSS Doppler speed (1 Hz), after outlier removal
    max_obd_clock_offset_s: float = 5.0  # search range for the OBD-to-phone clock offset
    max_gap_s: float = 1.0  # IMU gaps longer than this are not interpolated across
    # a trip whose speed never exceeds this holds no driving to estimate from (rejected)
    min_top_speed_mps: float = 2.0
    # GNSS speed: Doppler where the fix has it, else from positions (smoothed over a few fixes);
    # a Hampel filter replaces multipath outliers by the running median
    min_doppler_fraction: float = 0.5  # fewer fixes with Doppler speed: noted in the result
    position_speed_fixes: int = 3  # moving mean of the speed from positions, in fixes
    hampel_half_window_fixes: int = 3
    hampel_n_sigma: float = 3.0  # outlier: further than this many robust deviations
    hampel_min_deviation_mps: float = 0.05  # floor of the robust deviation (constant speed)
    max_gnss_speed_mps: float = 90.0  # GNSS speeds are clipped to [0, this]
    # OBD-to-phone clock offset (Sec. 3.1.1, trace synchronisation). Coarse: OBD against GNSS
    # acceleration; fine: OBD against the accelerometer's forward component
    obd_clock_min_overlap_s: float = 60.0  # shorter OBD/GNSS overlap: offset assumed 0
    obd_clock_rate_hz: float = 10.0  # grid of the coarse cross-correlation
    obd_clock_lowpass_hz: float = 0.3  # speeds smoothed before the coarse correlation
    obd_clock_min_correlation: float = 0.3  # a weaker correlation peak is not trusted
    obd_clock_refine_s: float = 0.8  # the fine search (and accepted change) is +- this
    obd_clock_refine_rate_hz: float = 50.0  # the fine correlation runs at about this rate
    obd_clock_highpass_hz: float = 0.05  # removes the grade's share of the forward force

    def __post_init__(self) -> None:
        _ = self.decimation  # validates

    @property
    def decimation(self) -> int:
        """The whole factor from `rate_hz` to `estimation_rate_hz` (1: none). ValueError when it
        is not whole or would leave the low-pass's band too close to the new Nyquist rate."""
        ratio = self.rate_hz / self.estimation_rate_hz
        step = round(ratio)
        if step < 1 or abs(ratio - step) > 1e-9:
            raise ValueError(
                f"preprocess.estimation_rate_hz ({self.estimation_rate_hz:g}) must divide "
                f"preprocess.rate_hz ({self.rate_hz:g}) by a whole number"
            )
        if self.estimation_rate_hz < 5.0 * self.lowpass_cutoff_hz:
            raise ValueError(
                f"preprocess.estimation_rate_hz ({self.estimation_rate_hz:g}) must be at least "
                f"5x preprocess.lowpass_cutoff_hz ({self.lowpass_cutoff_hz:g})"
            )
        return step


@dataclass(frozen=True)
class AlignmentParams:
    """Sec. 3.1.2: phone-to-vehicle coordinate alignment."""

    stationary_window_s: float = 1.0
    stationary_acc_std_mps2: float = 0.06  # accelerometer std within the window
    stationary_gyro_std_rps: float = 0.01  # gyroscope std (norm over axes) within the window
    stationary_speed_mps: float = 0.3
    min_stationary_s: float = 1.5  # shortest stop usable for the gyro bias (z_u wants >= 5 s)
    straight_yaw_rate_rps: float = 0.04  # "straight stretch": |yaw rate| below this
    min_forward_acc_mps2: float = 0.8  # |longitudinal acceleration| used to find y_u
    min_forward_samples: int = 400
    forward_min_speed_mps: float = 1.0  # accelerations used for y_u are faster than this
    reference_stop_s: float = 5.0  # z_u from the first stop at least this long (else longest)
    stop_trim_s: float = 0.3  # each stop's ends, where the car still rocks, are not averaged


@dataclass(frozen=True)
class PitchParams:
    """Sec. 3.2: pitch from the gyroscope (with roll coupling) and the accelerometer."""

    # complementary filter for the body roll that couples yaw into pitch: accelerometer roll
    # below 1 / (2 pi tau), integrated gyro roll rate above
    roll_time_constant_s: float = 2.0
    # the accelerometer roll's weight in that filter (ours): 1 / (sigma_acc^2 + (speed sigma *
    # yaw rate / g)^2), Eq. 3's lateral term being only as good as the speed (0: unweighted)
    roll_speed_sigma_mps: float = 0.2
    roll_acc_sigma_deg: float = 0.2
    # longitudinal acceleration from the accelerometer (not in the paper): the forward specific
    # force less gravity along the gyro's body pitch, f_y - g sin(P), above this frequency, the
    # speed's derivative below it (0: the speed's derivative alone, as the paper)
    accel_fusion_cutoff_hz: float = 0.05
    accel_fusion_lowpass_hz: float = 2.0  # the fused acceleration's vibration removed above this
    # which steps use the fused acceleration: "dynamics" (dive/squat, anchor selection),
    # "all" (also the accelerometer pitch, Eq. 4)
    accel_fusion_scope: Literal["dynamics", "all"] = "all"


@dataclass(frozen=True)
class AnchorParams:
    """Sec. 4.1.1: anchor snapshots."""

    # Table 1's fourth setting; the paper's best (0.7, 0.15) rejected the accelerometer pitch
    # wherever a speed-derived acceleration was poor. With the fused acceleration
    # (`PitchParams.accel_fusion_cutoff_hz`) it is good while braking and pulling away too:
    # tuning seeds 1-3, crowd Indiv-Prof AE90 0.264 (0.7, 0.15) -> 0.224, paper 0.198 -> 0.177;
    # (2.0, 0.5) was a little better still in the simulator (0.211, 0.172) but worse on the
    # real comma2k19 drive (AE50 0.152 -> 0.189)
    acc_thresh_mps2: float = 1.3
    jerk_thresh_mps3: float = 0.3
    bin_m: float = 2.0  # bin_acc
    min_speed_mps: float = 0.0  # stops are anchors too: at rest the accelerometer sees only gravity
    min_samples_per_bin: int = 5
    max_yaw_rate_rps: float = float("inf")  # not in the paper: optional turn rejection
    jerk_cutoff_hz: float = 0.5  # smoothing of the acceleration before differencing to jerk


@dataclass(frozen=True)
class DriftParams:
    """Sec. 4.1.2: on-the-go drift correction, Eq. 7."""

    min_window_fraction: float = 1.0 / 3.0  # wind_drift >= R_L / 3
    min_window_m: float = 60.0  # and never shorter than this (short segments)
    max_window_m: float = 600.0
    min_anchors: int = 2
    slope_prior_deg_per_m: float = 0.005  # prior std of the drift's slope (residual gyro bias)
    # the trip-only track (not in the paper): the drift linear in moving time between Eq. 7's
    # knots ("moving_time"), or in distance as the paper's lines ("distance")
    track_clock: Literal["moving_time", "distance"] = "moving_time"
    # ...and the same for the passes on road segments (Indiv-Prof, the similarity and
    # Agg-Anch-Prof, Sec. 4.1.2 and 4.3): their stored moving time, when they have one
    pass_clock: Literal["moving_time", "distance"] = "moving_time"
    slope_prior_deg_per_s: float = 0.05  # the same prior per second of moving time
    # with the drift in moving time, Eq. 7's knots are also no farther apart than this (s of
    # moving time; 0: Eq. 7's knots alone): the residual bias between two stops wanders in
    # time, and Eq. 7's 600 m at walking pace are minutes (tuning seeds: 15-20 s best, 30 s
    # half the gain, 60 s little; docs/method.md)
    max_knot_s: float = 20.0
    anchor_sigma_deg: float = 0.4  # typical noise of one anchor snapshot
    huber_threshold_sigma: float = 1.5  # anchors further off (robust sigmas) are down-weighted
    # trip-only profile: pieces between stops shorter than this join their neighbour
    min_piece_m: float = 30.0
    # ...and no bin the data does not support (not in the paper): none farther than this from
    # the piece's first or last anchor (a drift extrapolated from nothing)
    max_extrapolation_m: float = 150.0

    def __post_init__(self) -> None:
        for name in ("track_clock", "pass_clock"):
            value = getattr(self, name)
            if value not in ("moving_time", "distance"):
                raise ValueError(f"drift.{name} {value!r}: 'moving_time' or 'distance'")


@dataclass(frozen=True)
class EndsParams:
    """Where a trip's data can carry a profile (not in the paper). A trip starts and ends with
    the phone being put into and taken out of its holder and the car creeping out of and into a
    parking space: the gyroscope integrates angle the road never had there."""

    end_min_speed_mps: float = 2.0  # before the car first reaches this and after it last does
    # the phone turned by more than handling_angle_deg in pitch and roll within handling_window_s
    # is being handled: a car body pitches and rolls a few degrees, and a jolt (a pothole, a
    # kerb) swings back within the window
    handling_angle_deg: float = 15.0
    handling_window_s: float = 1.0
    handling_margin_s: float = 2.0  # samples this close to handling are left out as well
    min_supported_m: float = 50.0  # a shorter supported stretch: the trip is rejected


@dataclass(frozen=True)
class SuspensionParams:
    """Body pitch = road grade + k * longitudinal acceleration through the suspension mode.

    Not in the paper (it names the effect in Sec. 4.1.1 and 4.2 but does not model it).
    """

    enabled: bool = True
    natural_frequency_hz: float = 1.25  # mode of the fallback fit (no stops)
    damping_ratio: float = 0.5
    max_k_deg_per_mps2: float = 2.0
    min_trip_s: float = 10.0  # a shorter trip is not fitted (k = 0)
    # the event fit: windows where the car arrives at or leaves a stop, slower than
    # event_max_speed_mps, so that the road's grade under it does not change
    event_max_speed_mps: float = 3.5
    event_min_stop_s: float = 1.0  # stops shorter than this give no event
    event_min_motion_s: float = 0.8  # an arrival or departure shorter than this is no event
    event_horizon_s: float = 10.0  # an event reaches at most this far from its stop
    event_settle_s: float = 1.5  # an arrival window runs on into the stop by this much
    event_departure_lead_s: float = 1.0  # a departure window starts this long before moving
    min_events: int = 3  # fewer events: the fallback fit
    mode_lead_s: float = 5.0  # the mode filter starts this early (it forgets its start)
    event_fit_rate_hz: float = 50.0  # the mode is below 2 Hz: fitted at about this rate
    frequency_grid_hz: tuple[float, ...] = (0.9, 1.1, 1.3, 1.5, 1.8)  # modes tried
    damping_grid: tuple[float, ...] = (0.3, 0.45, 0.65)
    # the fallback fit (no stops): pitch rate on the modelled response's rate, in a band where
    # the speed-derived acceleration is trustworthy
    fallback_rate_hz: float = 20.0
    fallback_lowpass_hz: float = 4.0
    fallback_band_hz: tuple[float, float] = (0.15, 0.8)


@dataclass(frozen=True)
class OffsetParams:
    """Sec. 4.2: offset correction from the DEM."""

    method: OffsetMethod = "elevation"
    d_sim_m: float = 100.0  # similarity window, Eq. 7 of Sec. 4.2 (s = 1 / 2^var(P-Q))
    s_thresh: float = 0.7
    dem_grade_window_m: float = 60.0  # D of Eq. 6 (two DEM postings)
    min_region_m: float = 60.0
    min_region_anchors: int = 3  # Eq. 8 needs this many anchors in a region
    min_similarity_coverage: float = 1.0 / 3.0  # s is unknown where a window is emptier
    max_offset_deg: float = 8.0
    # elevation offset fit (not in the paper): the DEM's error as a correlated random field
    dem_error_sigma_m: float = 3.0
    dem_error_length_m: float = 250.0
    dem_white_sigma_m: float = 1.0
    min_weight: float = 0.4  # weight of the DEM where its shape disagrees with the gyro's
    chain_max_gap_m: float = 40.0  # a longer hole in the grade breaks the integrated profile
    fit_step_m: float = 10.0  # one elevation point every this many metres (30 m DEM)
    min_known_bins: int = 10  # fewer bins of known grade: no fit
    min_fit_points: int = 20  # fewer elevation points: no fit
    robust_iterations: int = 12  # Tukey biweight reweightings
    min_residual_scale_m: float = 0.3  # floor of the robust scale (the DEM's 1 m steps)
    inlier_weight: float = 0.05  # a point keeps at least this robust weight to count
    min_inliers: int = 10  # fewer (or less total weight): no fit
    min_fit_span_m: float = 180.0  # the inliers must span this much road
    gls_points_per_length: float = 5.0  # GLS points per dem_error_length_m of road
    gls_min_weight: float = 0.05  # similarity weight floor in the GLS white noise
    gls_min_redundancy: int = 5  # GLS rows beyond the unknowns needed for a slope
    # loop closures (not in the paper): where a trip passes a place again its elevation is
    # the same, whatever the DEM says
    revisit_radius_m: float = 8.0
    revisit_min_separation_m: float = 300.0
    revisit_step_m: float = 50.0
    closure_sigma_m_per_sqrt_m: float = 0.03  # error of the integrated grade over a distance
    closure_min_sigma_m: float = 0.5  # floor of a loop closure's error
    min_revisit_points: int = 10  # fewer elevation points: no loop closures


@dataclass(frozen=True)
class HeightParams:
    """The trip's level and drift from its height sources (`app.estimation.height`; not in the
    paper, which has the DEM only). Error-model sizes from real drives (docs/simulator.md)."""

    enabled: bool = True
    chain_max_gap_m: float = 40.0  # a longer hole in the grade breaks the integrated profile
    drift_knot_m: float = 500.0  # knots of the remaining grade drift
    drift_prior_deg: float = 0.05  # prior std of that drift at a knot (barometer only; 0: none)
    offset_prior_deg: float = 5.0  # weak prior on the offset (keeps a source-poor fit posed)
    robust_iterations: int = 4  # rounds of outlier rejection
    outlier_sigma: float = 4.0  # an observation this many sigmas of its error off is an outlier
    # GNSS altitude: metres of error, correlated over a minute (Philly drives: 2.6 m, 35-40 s)
    min_gnss_fixes: int = 10
    gnss_min_spacing_s: float = 1.0
    gnss_sigma_m: float = 3.0  # when the phone reports no vertical accuracy
    gnss_min_sigma_m: float = 1.5
    gnss_max_sigma_m: float = 30.0
    gnss_tau_s: float = 40.0
    # barometer: centimetres of noise, decimetres of wander over minutes, weather and cabin terms
    min_barometer_samples: int = 10
    barometer_bin_s: float = 5.0  # samples averaged into bins of this length
    barometer_sigma_m: float = 0.3  # wander after the modelled terms
    barometer_tau_s: float = 300.0
    barometer_weather_prior_m_per_h: float = 7.0
    barometer_cabin_prior_m_per_mps2: float = 0.01
    barometer_scale_prior: float = 0.05  # air temperature against the standard atmosphere
    # each pass's own level from the barometer (its anchors leave it off by a few tenths)
    pass_levels: bool = True
    pass_prior_deg: float = 0.3
    # ...applied only where the phone moved in its holder: a pass's level keeps the trip's
    # offset (the usual case) or is off by a slip of degrees (prior probability pass_slip_prior,
    # N(0, pass_slip_sigma_deg)); the barometer's level of a pass is trusted to
    # pass_model_sigma_deg beyond its fit's standard error (cabin and HVAC terms a pass cannot
    # separate). 0 probability: the Gaussian prior alone.
    pass_slip_prior: float = 0.05
    pass_slip_sigma_deg: float = 1.0
    pass_model_sigma_deg: float = 0.1
    pass_min_barometer_samples: int = 5
    pass_min_length_m: float = 60.0
    pass_barometer_sigma_m: float = 0.15  # over a pass: noise and a little wander
    pass_barometer_tau_s: float = 60.0
    # the pass's barometer samples averaged into bins of this length first: the Gauss-Markov
    # whitening of samples much closer than tau trusts their differences to millimetres, so
    # without it the fit rests on the pass's first and last samples and a 25 Hz barometer's
    # white noise (and the profile's time grid) moves the level by tenths of a degree
    pass_barometer_bin_s: float = 1.0


@dataclass(frozen=True)
class AggregationParams:
    """Sec. 4.3: truth discovery over anchors (2 m bins) and profiles (20 cm bins)."""

    method: AggregationMethod = "crh"
    profile_bin_m: float = 0.2  # bin_corr-gyr
    output_step_m: float = 1.0  # step of the published profile
    max_iterations: int = 20
    min_sources_for_weights: int = 3  # weights are estimated on bins with 3+ sources
    spread_floor_deg: float = 0.05  # per-bin spread floor (physical noise level)
    min_pass_samples: int = 10  # a pass with fewer usable IMU samples gives no product


@dataclass(frozen=True)
class EstimationParams:
    """All parameters of the per-trip pipeline and the aggregation."""

    preprocess: PreprocessParams = field(default_factory=PreprocessParams)
    alignment: AlignmentParams = field(default_factory=AlignmentParams)
    pitch: PitchParams = field(default_factory=PitchParams)
    anchors: AnchorParams = field(default_factory=AnchorParams)
    drift: DriftParams = field(default_factory=DriftParams)
    suspension: SuspensionParams = field(default_factory=SuspensionParams)
    offset: OffsetParams = field(default_factory=OffsetParams)
    height: HeightParams = field(default_factory=HeightParams)
    ends: EndsParams = field(default_factory=EndsParams)
    aggregation: AggregationParams = field(default_factory=AggregationParams)
    matching: MatchParams = field(default_factory=MatchParams)
    speed_source: Literal["auto", "obd", "gps"] = "auto"
    # the first and last trim_m of a trip never contribute to road segments: leaving and
    # entering car parks (walking-pace turns over kerbs) and privacy; the service uses
    # ROADGRADE_TRIM_M (200 m). The trip-only profile keeps them.
    trim_m: float = 100.0

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = (
                {g.name: getattr(v, g.name) for g in fields(v)}
                if hasattr(v, "__dataclass_fields__")
                else v
            )
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EstimationParams:
        """Build from a nested mapping (config file); unknown keys are an error."""
        base = cls()
        updates: dict[str, Any] = {}
        known = {f.name: f for f in fields(cls)}
        for key, value in data.items():
            if key not in known:
                raise ValueError(f"unknown parameter group {key!r}; known: {', '.join(known)}")
            current = getattr(base, key)
            if hasattr(current, "__dataclass_fields__"):
                if not isinstance(value, dict):
                    raise ValueError(f"parameter group {key!r} must be a table")
                sub_known = {g.name for g in fields(current)}
                for k in value:
                    if k not in sub_known:
                        raise ValueError(
                            f"unknown parameter {key}.{k}; known: {', '.join(sorted(sub_known))}"
                        )
                # TOML and JSON have no tuples: grids given as lists become tuples
                value = {
                    k: tuple(v)
                    if isinstance(v, list) and isinstance(getattr(current, k), tuple)
                    else v
                    for k, v in value.items()
                }
                updates[key] = replace(current, **value)
            else:
                updates[key] = value
        return replace(base, **updates)

    def with_overrides(self, dotted: dict[str, Any]) -> EstimationParams:
        """Apply ``{"anchors.acc_thresh_mps2": 0.9, ...}`` overrides."""
        nested: dict[str, Any] = {}
        for key, value in dotted.items():
            group, _, name = key.partition(".")
            if name:
                nested.setdefault(group, {})[name] = value
            else:
                nested[group] = value
        merged = self.to_dict()
        for g, v in nested.items():
            if isinstance(v, dict) and isinstance(merged.get(g), dict):
                merged[g].update(v)
            else:
                merged[g] = v
        return EstimationParams.from_dict(merged)
