"""Every threshold of the method as a named parameter with the paper's default.

The numeric core receives these plain dataclasses; the CLI and the service build them from
command-line options, a TOML/JSON config file or settings (see `app.config`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

OffsetMethod = Literal["elevation", "paper", "none"]
AggregationMethod = Literal["crh", "mean", "median", "gtm", "catd"]


@dataclass(frozen=True)
class PreprocessParams:
    """Sec. 3.1.1: resampling and filtering."""

    rate_hz: float = 200.0  # uniform timeline (the paper's sampling rate)
    lowpass_cutoff_hz: float = 4.0  # 2nd-order zero-phase Butterworth on accelerometer and gyro
    speed_lowpass_cutoff_hz: float = 0.5  # OBD-II speed (10 Hz) before differentiation
    gps_speed_lowpass_cutoff_hz: float = 0.2  # GNSS Doppler speed (1 Hz), after outlier removal
    max_obd_clock_offset_s: float = 5.0  # search range for the OBD-to-phone clock offset
    max_gap_s: float = 1.0  # IMU gaps longer than this are not interpolated across


@dataclass(frozen=True)
class AlignmentParams:
    """Sec. 3.1.2: phone-to-vehicle coordinate alignment."""

    stationary_window_s: float = 1.0
    stationary_acc_std_mps2: float = 0.06  # accelerometer std within the window
    stationary_gyro_rate_rps: float = 0.03  # gyroscope magnitude within the window
    stationary_speed_mps: float = 0.3
    min_stationary_s: float = 1.5  # shortest stop usable for the gyro bias (z_u wants >= 5 s)
    straight_yaw_rate_rps: float = 0.04  # "straight stretch": |yaw rate| below this
    min_forward_acc_mps2: float = 0.8  # |longitudinal acceleration| used to find y_u
    min_forward_samples: int = 400


@dataclass(frozen=True)
class PitchParams:
    """Sec. 3.2: pitch from the gyroscope (with roll coupling) and the accelerometer."""

    # complementary filter for the body roll that couples yaw into pitch: accelerometer roll
    # below 1 / (2 pi tau), integrated gyro roll rate above
    roll_time_constant_s: float = 2.0


@dataclass(frozen=True)
class AnchorParams:
    """Sec. 4.1.1: anchor snapshots."""

    acc_thresh_mps2: float = 0.7  # paper's best setting (Table 1)
    jerk_thresh_mps3: float = 0.15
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
    anchor_sigma_deg: float = 0.4  # typical noise of one anchor snapshot


@dataclass(frozen=True)
class SuspensionParams:
    """Body pitch = road grade + k * longitudinal acceleration through the suspension mode.

    Not in the paper (it names the effect in Sec. 4.1.1 and 4.2 but does not model it).
    """

    enabled: bool = True
    natural_frequency_hz: float = 1.25
    damping_ratio: float = 0.5
    max_k_deg_per_mps2: float = 2.0


@dataclass(frozen=True)
class OffsetParams:
    """Sec. 4.2: offset correction from the DEM."""

    method: OffsetMethod = "elevation"
    d_sim_m: float = 100.0  # similarity window, Eq. 7 of Sec. 4.2 (s = 1 / 2^var(P-Q))
    s_thresh: float = 0.7
    dem_grade_window_m: float = 60.0  # D of Eq. 6 (two DEM postings)
    min_region_m: float = 60.0
    max_offset_deg: float = 8.0
    # elevation offset fit (not in the paper): the DEM's error as a correlated random field
    dem_error_sigma_m: float = 3.0
    dem_error_length_m: float = 250.0
    dem_white_sigma_m: float = 1.0
    min_weight: float = 0.4  # weight of the DEM where its shape disagrees with the gyro's
    # loop closures (not in the paper): where a trip passes a place again its elevation is
    # the same, whatever the DEM says
    revisit_radius_m: float = 8.0
    revisit_min_separation_m: float = 300.0
    revisit_step_m: float = 50.0
    closure_sigma_m_per_sqrt_m: float = 0.03  # error of the integrated grade over a distance


@dataclass(frozen=True)
class AggregationParams:
    """Sec. 4.3: truth discovery over anchors (2 m bins) and profiles (20 cm bins)."""

    method: AggregationMethod = "crh"
    profile_bin_m: float = 0.2  # bin_corr-gyr
    output_step_m: float = 1.0  # step of the published profile
    max_iterations: int = 20
    min_sources_for_weights: int = 3  # weights are estimated on bins with 3+ sources
    spread_floor_deg: float = 0.05  # per-bin spread floor (physical noise level)


@dataclass(frozen=True)
class MatchParams:
    """HMM map matching (Newson & Krumm 2009)."""

    gps_sigma_m: float = 5.0
    search_radius_m: float = 35.0
    transition_beta_m: float = 5.0
    max_candidates: int = 8
    min_pass_m: float = 10.0
    min_sigma_m: float = 2.0  # a fix's reported accuracy is clipped to [min_sigma_m, max_sigma_m]
    max_sigma_m: float = 25.0
    max_backtrack_m: float = 5.0  # GNSS noise tolerated backwards along a segment between fixes
    max_transition_cost: float = 20.0  # |route - odometer| beyond this many beta: impossible
    odometer_rel_tolerance: float = 0.02  # odometer scale uncertainty, widens beta per metre
    odometer_slope_sd: float = 0.05  # prior sd of the route-per-odometer slope around 1
    odometer_slope_change_sd: float = 0.002  # sd of its drift over odometer_slope_change_per_m
    odometer_slope_change_per_m: float = 2000.0
    gnss_tau_s: float = 45.0  # correlation time of the slowly varying GNSS error
    gnss_white_sigma_m: float = 1.5  # white part of the GNSS error (the rest is correlated)
    max_end_overshoot_m: float = 12.0  # a fix this far beyond a segment's end is not on it
    lane_offset_sigma_m: float = 3.0  # prior sd of driving beside the road centreline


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
