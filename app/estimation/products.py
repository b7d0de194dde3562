"""Intermediate products of the per-trip pipeline, as stored between the two stages.

The per-trip stage (`app.estimation.pipeline.estimate_trip`) turns one trip into `PassProduct`s,
one per traversal of a road segment; the cross-trip stage (`app.aggregation.segment`) reads the
passes of one segment from any number of trips. All arrays of a pass are on fixed grids that
start at the segment's first coordinate and run in the segment's geometry direction, so passes
driven in either direction line up bin by bin: element ``i`` of a grid with step ``s`` covers
``[(i0 + i) * s, (i0 + i + 1) * s)`` metres along the segment.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class PassProduct:
    """One trip's traversal of one segment.

    Attributes
    ----------
    trip_id, source_id : the trip, and its truth-discovery source (phone in vehicle).
    segment_id : the road segment.
    direction : +1 when driven in the geometry's direction, -1 against it (grades below are
        already sign-flipped into the geometry direction).
    profile_step_m : step of the profile grid (bin_corr-gyr, 0.2 m).
    profile_i0 : index of the first profile bin.
    gyro_deg : (n,) float32 gyroscope pitch (Eq. 1), bias- and suspension-corrected, before drift
        correction: its level and drift are arbitrary. NaN where not observed.
    time_s : (n,) float32 seconds since the pass started, per profile bin (drift grows in time).
    indiv_deg : (n,) float32 Indiv-Prof: `gyro_deg` drift-corrected against this trip's own
        offset-corrected anchors (Sec. 4.1.2).
    anchor_step_m : step of the anchor grid (bin_acc, 2 m).
    anchor_i0 : index of the first anchor bin.
    anchor_deg : (m,) float32 anchor snapshots (Sec. 4.1.1) before offset correction; NaN where
        the pass has no stable-driving sample.
    dem_grade_deg : (m,) float32 grade from the DEM (Eq. 6) on the anchor grid, NaN if no DEM.
    similarity : (m,) float32 shape similarity between DEM and gyro grade (Sec. 4.2) per anchor
        bin, NaN if no DEM.
    t_start_s, t_end_s : trip-clock times of the pass (private, never published).
    moving_time_s : (n,) float32 seconds of moving time since the pass started, per profile bin:
        the clock stands still at the stops, where the gyro rate is zeroed (ours; the drift is
        linear in it between Eq. 7's knots, `drift.pass_clock`). None for a pass stored before
        it existed: its drift is then linear in distance, the paper's lines.
    """

    trip_id: str
    source_id: str
    segment_id: str
    direction: int
    profile_i0: int
    gyro_deg: np.ndarray
    time_s: np.ndarray
    indiv_deg: np.ndarray
    anchor_i0: int
    anchor_deg: np.ndarray
    dem_grade_deg: np.ndarray
    similarity: np.ndarray
    t_start_s: float = 0.0
    t_end_s: float = 0.0
    profile_step_m: float = 0.2
    anchor_step_m: float = 2.0
    # Sec. 4.2 offset of the trip's pitch (in its direction of travel); the pass's anchors in the
    # geometry direction are corrected by anchor_deg - direction * offset_deg
    offset_deg: float = 0.0
    moving_time_s: np.ndarray | None = None

    _ARRAYS = ("gyro_deg", "time_s", "indiv_deg", "anchor_deg", "dem_grade_deg", "similarity")

    @property
    def start_m(self) -> float:
        return self.profile_i0 * self.profile_step_m

    @property
    def end_m(self) -> float:
        return (self.profile_i0 + self.gyro_deg.size) * self.profile_step_m

    @property
    def n_anchors(self) -> int:
        return int(np.isfinite(self.anchor_deg).sum())

    def to_dict(self) -> dict[str, Any]:
        """Plain dict with float32 numpy arrays (the store packs the arrays compactly)."""
        d: dict[str, Any] = {
            k: getattr(self, k)
            for k in (
                "trip_id",
                "source_id",
                "segment_id",
                "direction",
                "profile_i0",
                "anchor_i0",
                "t_start_s",
                "t_end_s",
                "profile_step_m",
                "anchor_step_m",
                "offset_deg",
            )
        }
        for k in self._ARRAYS:
            d[k] = np.asarray(getattr(self, k), dtype=np.float32)
        if self.moving_time_s is not None:
            d["moving_time_s"] = np.asarray(self.moving_time_s, dtype=np.float32)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PassProduct:
        kw = dict(d)
        for k in cls._ARRAYS:
            kw[k] = np.asarray(kw[k], dtype=np.float32)
        if kw.get("moving_time_s") is not None:
            kw["moving_time_s"] = np.asarray(kw["moving_time_s"], dtype=np.float32)
        return cls(**kw)


@dataclass
class CalibrationReport:
    """How well the phone-to-vehicle alignment (Sec. 3.1.2) could be determined.

    quality is in [0, 1]: 1 for a long level stop and many straight accelerations.
    """

    method: str
    quality: float
    stationary_s: float
    n_stops: int
    forward_samples: int
    gyro_bias_rps: tuple[float, float, float]
    rotation: list[list[float]]
    notes: list[str] = field(default_factory=list)


@dataclass
class TrackProfile:
    """The trip's own grade along its path (trip-only mode, no road map).

    distance_m : (n,) metres along the trip's path from its start, step `step_m`.
    grade_deg : (n,) drift-corrected grade, NaN where unknown.
    lon_deg, lat_deg : (n,) position of each profile point.
    """

    step_m: float
    distance_m: np.ndarray
    grade_deg: np.ndarray
    lon_deg: np.ndarray
    lat_deg: np.ndarray
    time_s: np.ndarray


@dataclass
class TripResult:
    """Everything the per-trip stage produced for one trip.

    status is ``"processed"`` or ``"rejected"`` (then `reason` says why and `passes` is empty).
    `offset_deg` is subtracted from this trip's anchor snapshots (Sec. 4.2, Eq. 8).
    """

    trip_id: str
    device_id: str
    vehicle_id: str | None
    source_id: str
    status: str
    reason: str | None = None
    speed_source: str = ""
    offset_deg: float = 0.0
    offset_method: str = "none"
    # the joint height fit (offset_method "heights"): the offset's standard error (deg) and
    # what each source carried (share of the weight, observations, residual scale, terms)
    offset_se_deg: float | None = None
    level_sources: dict[str, Any] = field(default_factory=dict)
    suspension_k_deg_per_mps2: float = 0.0  # dive (braking)
    suspension_k_squat_deg_per_mps2: float = 0.0  # squat (pulling away)
    obd_clock_offset_s: float = 0.0
    calibration: CalibrationReport | None = None
    passes: list[PassProduct] = field(default_factory=list)
    track: TrackProfile | None = None
    notes: list[str] = field(default_factory=list)
    stage_seconds: dict[str, float] = field(default_factory=dict)
    signals: Any = field(default=None, repr=False)  # per-sample diagnostics (keep_signals)

    @property
    def segments_covered(self) -> list[str]:
        return sorted({p.segment_id for p in self.passes})

    @property
    def n_anchors(self) -> int:
        return sum(p.n_anchors for p in self.passes)

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary for the trip status endpoint and the CLI."""
        cal = self.calibration
        return {
            "status": self.status,
            "reason": self.reason,
            "speed_source": self.speed_source,
            "segments_covered": len(self.segments_covered),
            "passes": len(self.passes),
            "anchors_found": self.n_anchors,
            "calibration_quality": None if cal is None else round(cal.quality, 3),
            "calibration_method": None if cal is None else cal.method,
            "offset_deg": round(self.offset_deg, 4),
            "offset_method": self.offset_method,
            "offset_se_deg": None if self.offset_se_deg is None else round(self.offset_se_deg, 4),
            "level_sources": self.level_sources,
            "suspension_k_deg_per_mps2": round(self.suspension_k_deg_per_mps2, 4),
            "suspension_k_squat_deg_per_mps2": round(self.suspension_k_squat_deg_per_mps2, 4),
            "obd_clock_offset_s": round(self.obd_clock_offset_s, 3),
            "notes": list(self.notes),
        }


def grade_summary(grade_deg: np.ndarray) -> tuple[float | None, float | None]:
    """(mean grade, steepest grade) in degrees of a profile (n,), NaN where unknown; (None,
    None) without a known bin. The mean is the angle of the mean rise over run."""
    g = np.asarray(grade_deg, dtype=float)
    known = g[np.isfinite(g)]
    if known.size == 0:
        return None, None
    mean = float(np.degrees(np.arctan(np.mean(np.tan(np.radians(known))))))
    return mean, float(known[int(np.argmax(np.abs(known)))])


@dataclass
class SegmentEstimate:
    """The aggregated grade profile of one segment (Agg-Prof-Final), in geometry direction.

    grade_deg : (n,) on a grid of `step_m` from the segment start, NaN where unknown.
    spread_deg : (n,) per-bin weighted spread of the passes around the estimate (floored).
    anchors_deg : (m,) Agg-Anch on the 2 m grid.
    source_weights : truth-discovery weight of each source on this segment.
    """

    segment_id: str
    length_m: float
    step_m: float
    grade_deg: np.ndarray
    spread_deg: np.ndarray
    n_obs: np.ndarray
    anchors_deg: np.ndarray
    n_trips: int
    n_sources: int
    n_devices: int
    method: str
    source_weights: dict[str, float] = field(default_factory=dict)

    @property
    def coverage(self) -> float:
        return float(np.isfinite(self.grade_deg).mean()) if self.grade_deg.size else 0.0

    @property
    def mean_grade_deg(self) -> float | None:
        """The mean rise over run where the profile is known, as an angle (deg): the mean of
        tan(grade) over the known bins (their elevation change over their length)."""
        return grade_summary(self.grade_deg)[0]

    @property
    def max_grade_deg(self) -> float | None:
        """The profile's steepest known bin, signed (deg; > 0 uphill in geometry direction)."""
        return grade_summary(self.grade_deg)[1]
