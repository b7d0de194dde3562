"""Profiles along the trip's own path (distance travelled), with no road map.

Used for the trip-only mode (`roadgrade estimate TRIP` without --roads) and, with a map, for the
per-trip offset fit: the trip is cut into pieces at its stops (the paper cuts its route at
intersections and stop signs, Sec. 3.1.1) and each piece is drift-corrected on its own.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from app.estimation.drift import correct_profile
from app.estimation.grid import bin_mean, coarse_mean
from app.estimation.params import DriftParams


@dataclass
class TrackBins:
    """Trip-level bins along the odometer.

    profile grid (step `step_m`, n bins): gyro_deg, time_s, grade_deg (drift-corrected, no
    offset); anchor grid (step `anchor_step_m`, m bins): anchor_deg, gyro_deg_2m, grade_deg_2m.
    """

    step_m: float
    anchor_step_m: float
    gyro_deg: np.ndarray
    time_s: np.ndarray
    grade_deg: np.ndarray
    anchor_deg: np.ndarray
    gyro_deg_2m: np.ndarray
    grade_deg_2m: np.ndarray
    time_2m_s: np.ndarray
    pieces: list[tuple[float, float]]

    @property
    def distance_m(self) -> np.ndarray:
        return (np.arange(self.gyro_deg.size) + 0.5) * self.step_m

    @property
    def distance_2m(self) -> np.ndarray:
        return (np.arange(self.anchor_deg.size) + 0.5) * self.anchor_step_m

    def with_offset(self, offset_deg: float) -> np.ndarray:
        return self.grade_deg - offset_deg


def track_bins(
    t_s: np.ndarray,
    odometer_m: np.ndarray,
    gyro_deg: np.ndarray,
    acc_deg: np.ndarray,
    stable: np.ndarray,
    use: np.ndarray,
    stop_odometer_m: np.ndarray,
    drift: DriftParams,
    step_m: float = 0.2,
    anchor_step_m: float = 2.0,
    min_samples_per_bin: int = 5,
) -> TrackBins:
    """Bin the trip along its odometer and drift-correct it piece by piece (pieces end at stops)."""
    total = float(odometer_m[use].max()) if use.any() else 0.0
    n = int(total / step_m) + 1
    factor = round(anchor_step_m / step_m)
    m = int(np.ceil(n / factor))
    idx = np.floor(odometer_m / step_m).astype(np.int64)
    idx[~use] = -1
    g_bins, _ = bin_mean(idx, gyro_deg, n)
    t_bins, _ = bin_mean(idx, t_s - t_s[0], n)
    aidx = np.floor(odometer_m / anchor_step_m).astype(np.int64)
    aidx[~(use & stable)] = -1
    a_bins, _ = bin_mean(aidx, acc_deg, m, min_samples_per_bin)
    g2 = coarse_mean(g_bins, 0, factor, 0, m)
    t2 = coarse_mean(t_bins, 0, factor, 0, m)
    # pieces between stops (a stop is a point of zero progress on the odometer)
    cuts = np.unique(np.concatenate(([0.0], stop_odometer_m, [total])))
    cuts = cuts[(cuts >= 0) & (cuts <= total)]
    merged: list[float] = [float(cuts[0])]
    for c in cuts[1:]:
        if c - merged[-1] >= drift.min_piece_m:  # shorter pieces join their neighbour
            merged.append(float(c))
    if merged[-1] < total:
        merged[-1] = total
    pieces = list(itertools.pairwise(merged))
    grade = np.full(n, np.nan)
    x = (np.arange(n) + 0.5) * step_m
    xa = (np.arange(m) + 0.5) * anchor_step_m
    for lo, hi in pieces:
        sel = (x >= lo) & (x < hi)
        sela = (xa >= lo) & (xa < hi)
        out = correct_profile(g_bins[sel], x[sel], a_bins[sela], xa[sela], g2[sela], hi - lo, drift)
        if out is not None:
            grade[sel] = out
    grade2 = coarse_mean(grade, 0, factor, 0, m)
    return TrackBins(step_m, anchor_step_m, g_bins, t_bins, grade, a_bins, g2, grade2, t2, pieces)
