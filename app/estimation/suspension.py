"""Dive and squat: body pitch = road grade + F(k_dive a- + k_squat a+), F the suspension's
pitch mode, a- and a+ the braking and the accelerating parts of the longitudinal acceleration.

Braking pitches the nose down and pulling away pitches it up, by a few tenths of a degree per
m/s^2 through a ~1-1.5 Hz damped mode (Sec. 4.1.1 names the effect; Sec. 4.2 blames it for
y_u errors); suspension geometry (anti-dive, anti-squat) makes squat smaller than dive. Every
trip brakes at the same stops, so an estimator that ignores this is biased the same way in every
trip near intersections and aggregation cannot remove it. The two gradients and the mode are
fitted per trip on the moments it arrives at and leaves its stops, where the car moves a metre
or two and the road's grade under it does not change.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.estimation import filters
from app.estimation.params import SuspensionParams
from app.estimation.preprocess import lowpass


@dataclass
class SuspensionFit:
    """Dive (braking) and squat (accelerating) gradients in deg per m/s^2, and the mode."""

    k_deg_per_mps2: float
    freq_hz: float
    damping: float
    correlation: float
    k_squat_deg_per_mps2: float | None = None  # None: the same as dive

    @property
    def k_squat(self) -> float:
        return (
            self.k_deg_per_mps2 if self.k_squat_deg_per_mps2 is None else self.k_squat_deg_per_mps2
        )

    def pitch_deg(self, accel_mps2: np.ndarray, rate_hz: float) -> np.ndarray:
        """Modelled suspension pitch (deg) on the timeline."""
        drive = np.where(accel_mps2 < 0.0, self.k_deg_per_mps2, self.k_squat) * accel_mps2
        return mode_response(drive, self.freq_hz, self.damping, rate_hz)


def _mode_filter(
    freq_hz: float, damping: float, rate_hz: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    w = 2 * np.pi * freq_hz
    b, a = filters.bilinear([w * w], [1.0, 2 * damping * w, w * w], fs=rate_hz)
    return b, a, filters.lfilter_zi(b, a)


def mode_response(
    x: np.ndarray,
    freq_hz: float,
    damping: float,
    rate_hz: float,
    coeffs: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Causal unit-gain response of a damped 2nd-order mode (bilinear transform), starting in
    equilibrium with the first input value."""
    b, a, zi = coeffs if coeffs is not None else _mode_filter(freq_hz, damping, rate_hz)
    return filters.lfilter(b, a, x, zi=zi * (x[0] if x.size else 0.0))


def _event_windows(
    speed_mps: np.ndarray, stops: list[tuple[int, int]], rate_hz: float, params: SuspensionParams
) -> list[slice]:
    """Sample windows around arrivals at and departures from stops, while slower than
    `event_max_speed_mps`.

    In those windows the car moves a few metres, so the road grade under it barely changes.
    """
    out: list[slice] = []
    n = speed_mps.size
    settle = int(params.event_settle_s * rate_hz)
    horizon = int(params.event_horizon_s * rate_hz)
    min_motion = params.event_min_motion_s * rate_hz
    # samples where the car is no longer slow
    fast = np.flatnonzero(speed_mps >= params.event_max_speed_mps)
    for s0, s1 in stops:
        if s1 - s0 < params.event_min_stop_s * rate_hz:
            continue
        # arrival: back from the stop to the last fast sample (at most `horizon` back)
        k = np.searchsorted(fast, s0) - 1
        i = max(int(fast[k]) if k >= 0 else 0, s0 - horizon, 0)
        if s0 - i > min_motion:
            out.append(slice(i, min(s0 + settle, n)))
        # departure: forward from the stop to the first fast sample
        k = np.searchsorted(fast, s1)
        j = min(int(fast[k]) if k < fast.size else n - 1, s1 + horizon, n - 1)
        if j - s1 > min_motion:
            out.append(slice(max(s1 - int(params.event_departure_lead_s * rate_hz), 0), j))
    return out


def _event_fit(
    pitch_deg: np.ndarray,
    accel_mps2: np.ndarray,
    speed_mps: np.ndarray,
    stops: list[tuple[int, int]],
    rate_hz: float,
    params: SuspensionParams,
) -> SuspensionFit | None:
    """k and the mode from the body's pitch while arriving at and leaving stops.

    theta_gyro(t) = c_event + k F(a)(t) inside each window (per-window level removed), fitted
    by least squares for each mode on the grid `frequency_grid_hz` x `damping_grid`; the
    best-fitting mode wins.
    """
    wins = _event_windows(speed_mps, stops, rate_hz, params)
    if len(wins) < params.min_events:
        return None
    best: SuspensionFit | None = None
    best_score = -np.inf
    lead = int(params.mode_lead_s * rate_hz)
    ctx = [slice(max(w.start - lead, 0), w.stop) for w in wins]
    # every window's context as one row of a padded 2-D array (padded at the end with its last
    # value, which a causal filter never sees before the end): one filter call per mode
    width = max(c.stop - c.start for c in ctx)
    acc = np.empty((len(ctx), width))
    for r, c in enumerate(ctx):
        seg = accel_mps2[c]
        acc[r, : seg.size] = seg
        acc[r, seg.size :] = seg[-1]
    # braking and accelerating respond apart: rows [0, R) the braking, [R, 2 R) the accelerating
    parts = np.concatenate((np.minimum(acc, 0.0), np.maximum(acc, 0.0)))
    offsets = np.array([w.start - c.start for w, c in zip(wins, ctx, strict=True)])
    lengths = np.array([w.stop - w.start for w in wins])
    # each window's samples of its row, windows in turn, as flat indices into `parts`: (2, N)
    starts = np.concatenate(([0], np.cumsum(lengths)[:-1]))
    within = np.arange(int(lengths.sum())) - np.repeat(starts, lengths)
    flat = (np.repeat(np.arange(len(wins)) * width + offsets, lengths) + within)[None, :]
    flat = flat + np.array([[0], [len(wins) * width]])
    ys = [pitch_deg[w] - pitch_deg[w].mean() for w in wins]
    y = np.concatenate(ys)
    yy = max(float((y * y).sum()), 1e-12)
    for f in params.frequency_grid_hz:
        for z in params.damping_grid:
            b, a, zi = _mode_filter(f, z, rate_hz)
            resp = filters.lfilter(b, a, parts, axis=1, zi=zi[None, :] * parts[:, :1])
            # (2, N) each part's response in the windows, less each window's mean
            inside = resp.ravel()[flat]
            means = np.add.reduceat(inside, starts, axis=1) / lengths
            x = np.ascontiguousarray((inside - np.repeat(means, lengths, axis=1)).T)
            if not np.isfinite(x).all() or (x * x).sum(axis=0).min() <= 0:
                continue
            # least squares by the 2 x 2 normal equations (the two columns, braking and
            # accelerating, hardly overlap: well conditioned; lstsq's SVD took 10x as long)
            k_dive, k_squat = np.linalg.solve(x.T @ x, x.T @ y)
            score = 1.0 - float(((y - x @ np.array([k_dive, k_squat])) ** 2).sum()) / yy
            if score > best_score:
                best_score = score
                best = SuspensionFit(
                    float(k_dive), f, z, float(np.sqrt(max(score, 0.0))), float(k_squat)
                )
    return best


def estimate_suspension(
    pitch_gyro_deg: np.ndarray,
    accel_mps2: np.ndarray,
    stationary: np.ndarray,
    rate_hz: float,
    params: SuspensionParams,
    stops: list[tuple[int, int]] | None = None,
    speed_mps: np.ndarray | None = None,
) -> SuspensionFit:
    """Fit k (deg per m/s^2) from the gyroscope pitch and the longitudinal acceleration.

    Uses the pitch while arriving at and leaving stops when the trip has at least `min_events`
    such moments, else a regression of the pitch rate on the rate of the modelled response in
    `fallback_band_hz` (where the speed-derived acceleration is trustworthy).

    Parameters
    ----------
    pitch_gyro_deg, accel_mps2 : (n,) gyro pitch (Eq. 1) and longitudinal acceleration.
    stationary : (n,) bool; stops : stationary sample ranges; speed_mps : (n,) speed.
    """
    default = SuspensionFit(0.0, params.natural_frequency_hz, params.damping_ratio, 0.0)
    if not params.enabled or pitch_gyro_deg.size < params.min_trip_s * rate_hz:
        return default
    if stops and speed_mps is not None:
        # the mode is below 2 Hz and the pitch already low-passed at 4 Hz: fit at a lower rate
        dec = max(round(rate_hz / params.event_fit_rate_hz), 1)
        fit = _event_fit(
            pitch_gyro_deg[::dec],
            accel_mps2[::dec],
            speed_mps[::dec],
            [(s0 // dec, s1 // dec) for s0, s1 in stops],
            rate_hz / dec,
            params,
        )
        if fit is not None:
            fit.k_deg_per_mps2 = float(np.clip(fit.k_deg_per_mps2, 0.0, params.max_k_deg_per_mps2))
            fit.k_squat_deg_per_mps2 = float(np.clip(fit.k_squat, 0.0, params.max_k_deg_per_mps2))
            return fit
    dec = max(round(rate_hz / params.fallback_rate_hz), 1)
    r = rate_hz / dec
    p = lowpass(pitch_gyro_deg, params.fallback_lowpass_hz, rate_hz)[::dec]
    a = accel_mps2[::dec]
    moving = ~stationary[::dec]
    p_rate = np.gradient(p, 1.0 / r)
    lo_hz, hi_hz = params.fallback_band_hz
    band = filters.butter(2, (lo_hz / (0.5 * r), hi_hz / (0.5 * r)), "band")
    y = filters.sosfiltfilt(band, p_rate)
    u = np.gradient(mode_response(a, params.natural_frequency_hz, params.damping_ratio, r), 1.0 / r)
    u = filters.sosfiltfilt(band, u)
    uu = float((u[moving] ** 2).sum())
    if uu <= 0:
        return default
    k = float((y[moving] * u[moving]).sum() / uu)
    corr = float(np.corrcoef(y[moving], u[moving])[0, 1])
    return SuspensionFit(
        float(np.clip(k, 0.0, params.max_k_deg_per_mps2)),
        params.natural_frequency_hz,
        params.damping_ratio,
        corr,
    )
