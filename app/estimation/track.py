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
from app.estimation.grid import bin_mean, bin_means_bridged, coarse_mean
from app.estimation.params import DriftParams, EndsParams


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


def supported_span(
    speed_mps: np.ndarray, pitch_roll_rate_rps: np.ndarray, rate_hz: float, params: EndsParams
) -> tuple[int, int, int]:
    """The samples [i0, i1) of the trip that can carry a profile, and how many times the phone
    was handled (turned by more than `handling_angle_deg` in pitch and roll within
    `handling_window_s`: no car body does that, and a jolt swings back within the window).

    speed_mps : (n,) vehicle speed; pitch_roll_rate_rps : (n, 2) the pitch and roll rates
    (rad/s) in the vehicle frame. The span is the longest stretch by distance between handling
    events (with `handling_margin_s` either side), without the creeping start and end (slower
    than `end_min_speed_mps`).
    """
    win = max(round(params.handling_window_s * rate_hz), 1)
    angle = np.cumsum(pitch_roll_rate_rps, axis=0) / rate_hz
    turned = np.zeros(speed_mps.size)
    if angle.shape[0] > win:
        d = angle[win:] - angle[:-win]
        # the angle's norm as sqrt(x^2 + y^2) (np.hypot's overflow-safe libm call: 4x slower)
        turned[win:] = np.degrees(np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]))
    handled = turned > params.handling_angle_deg
    margin = round(params.handling_margin_s * rate_hz) + win
    grown = handled
    if handled.any():
        # a window's angle is stamped at its end: grow back over the window and the margin
        # (a sample is grown when a handled one lies within `margin` either side: a running
        # count of the handled samples, exact in integers)
        count = np.concatenate(([0], np.cumsum(handled, dtype=np.int64)))
        idx = np.arange(handled.size)
        hi = np.minimum(idx + margin + 1, handled.size)
        grown = count[hi] > count[np.maximum(idx - margin, 0)]
    events = int(np.count_nonzero(np.diff(np.concatenate(([0], handled.astype(np.int8)))) == 1))
    free = ~grown
    d = np.diff(np.concatenate(([0], free.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    if starts.size == 0:
        return 0, 0, events
    dist = np.array([float(np.sum(speed_mps[a:b])) for a, b in zip(starts, ends, strict=True)])
    k = int(np.argmax(dist))
    a, b = int(starts[k]), int(ends[k])
    moving = np.flatnonzero(speed_mps[a:b] >= params.end_min_speed_mps)
    if moving.size == 0:
        return a, a, events
    return a + int(moving[0]), a + int(moving[-1]) + 1, events


def moving_clock(
    stops: list[tuple[int, int]], n_samples: int, rate_hz: float
) -> tuple[np.ndarray, np.ndarray]:
    """The moving clock's knots: (time since the first sample, moving time), both (k,) s.

    Moving time stands still through the stationary sample ranges `stops` (where the gyro rate
    is zeroed, so no drift gathers) and runs with the clock elsewhere; piecewise linear, so
    `np.interp(t, *knots)` gives it at any time t.
    """
    t = [0.0]
    mt = [0.0]
    for a, b in sorted(stops):
        ta, tb = a / rate_hz, b / rate_hz
        m_a = mt[-1] + (ta - t[-1])
        t += [ta, tb]
        mt += [m_a, m_a]
    t_end = max(n_samples / rate_hz, t[-1])
    t.append(t_end)
    mt.append(mt[-1] + (t_end - t[-2]))
    return np.asarray(t), np.asarray(mt)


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
    moving_clock: tuple[np.ndarray, np.ndarray] | None = None,
) -> TrackBins:
    """Bin the trip along its odometer and drift-correct it piece by piece (pieces end at stops).

    moving_clock : knots (time since the first sample, moving time), both (k,) in s, of the
    piecewise-linear moving clock (it stands still at stops, where the gyro rate is zeroed;
    `moving_clock`), or None; with it and `drift.track_clock` = "moving_time" the drift is
    linear in moving time between Eq. 7's knots (`drift.correct_profile`).
    """
    total = float(odometer_m[use].max()) if use.any() else 0.0
    n = int(total / step_m) + 1
    factor = round(anchor_step_m / step_m)
    m = int(np.ceil(n / factor))
    g_bins, t_bins = bin_means_bridged(odometer_m / step_m, use, n, gyro_deg, t_s - t_s[0])
    aidx = np.floor(odometer_m / anchor_step_m).astype(np.int64)
    aidx[~(use & stable)] = -1
    a_bins, _ = bin_mean(aidx, acc_deg, m, min_samples_per_bin)
    g2 = coarse_mean(g_bins, 0, factor, 0, m)
    t2 = coarse_mean(t_bins, 0, factor, 0, m)
    clock, clock2 = None, None
    if moving_clock is not None and drift.track_clock == "moving_time":
        clock = np.interp(t_bins, *moving_clock)  # NaN where the bin is empty
        clock2 = np.interp(t2, *moving_clock)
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
    # both grids increase: a piece [lo, hi) is a slice of each
    bounds = np.searchsorted(x, np.asarray(pieces, dtype=float).reshape(-1, 2), side="left")
    bounds_a = np.searchsorted(xa, np.asarray(pieces, dtype=float).reshape(-1, 2), side="left")
    for (lo, hi), (i0, i1), (j0, j1) in zip(
        pieces, bounds.tolist(), bounds_a.tolist(), strict=True
    ):
        sel, sela = slice(i0, i1), slice(j0, j1)
        out = correct_profile(
            g_bins[sel],
            x[sel],
            a_bins[sela],
            xa[sela],
            g2[sela],
            hi - lo,
            drift,
            None if clock is None else clock[sel],
            None if clock2 is None else clock2[sela],
        )
        if out is not None:
            anchored = xa[sela][np.isfinite(a_bins[sela]) & np.isfinite(g2[sela])]
            far = (x[sel] < anchored.min() - drift.max_extrapolation_m) | (
                x[sel] > anchored.max() + drift.max_extrapolation_m
            )
            grade[sel] = np.where(far, np.nan, out)
    grade2 = coarse_mean(grade, 0, factor, 0, m)
    return TrackBins(step_m, anchor_step_m, g_bins, t_bins, grade, a_bins, g2, grade2, t2, pieces)
