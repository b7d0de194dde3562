"""What map matching returns."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class MatchingError(ValueError):
    """Inputs to `match_trip` that cannot be matched: the message names the array and problem."""


@dataclass
class MatchedPass:
    """One drive along one segment.

    Attributes
    ----------
    segment_index : int, index into `RoadNetwork.segments`.
    direction : int, +1 along the segment geometry, -1 against it.
    start, stop : int, the IMU sample slice ``[start, stop)`` on this segment.
    """

    segment_index: int
    direction: int
    start: int
    stop: int


@dataclass
class MatchResult:
    """Per IMU sample and per GNSS fix: which segment, which way, where along it.

    Attributes
    ----------
    segment_index : (n_samples,) int32, -1 where unmatched.
    direction : (n_samples,) int8, +1 / -1, 0 where unmatched.
    distance_m : (n_samples,) float64, distance along the segment geometry from its first
        coordinate (whatever the direction of travel), NaN where unmatched. Refined by the
        odometer (see `app.matching.refine`).
    fix_segment_index : (n_fixes,) int32, -1 where unmatched.
    fix_direction : (n_fixes,) int8.
    fix_distance_m : (n_fixes,) float64, the fix projected onto the matched segment, metres
        from its first coordinate; NaN where unmatched.
    fix_offset_m : (n_fixes,) float64, perpendicular distance fix -> matched point, metres.
    passes : list of MatchedPass, in sample order, not overlapping.
    """

    segment_index: np.ndarray
    direction: np.ndarray
    distance_m: np.ndarray
    fix_segment_index: np.ndarray
    fix_direction: np.ndarray
    fix_distance_m: np.ndarray
    fix_offset_m: np.ndarray
    passes: list[MatchedPass]

    @property
    def matched_fraction(self) -> float:
        """Fraction of IMU samples on a segment."""
        n = self.segment_index.size
        return float((self.segment_index >= 0).sum() / n) if n else 0.0
