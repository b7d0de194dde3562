"""Sec. 4.1.2: on-the-go drift correction of the gyroscope profile against anchor snapshots.

The paper fits least-squares lines to (gyro - anchors) in windows of
wind_drift = max(R_L / 3, max(D_anch)) (Eq. 7). Here the windowed lines are joined into one
continuous piecewise-linear drift with knots every wind_drift (a line per window whose ends
agree), fitted by least squares with a light curvature penalty that keeps windows without
anchors well posed, and one Huber reweighting against outlying anchors.

Ours: given each bin's moving time (the clock stopped at the stops, where the gyro rate is
zeroed), the drift is linear in moving time between the knots, and knots are added so that none
is more than `DriftParams.max_knot_s` of moving time from the next (a residual gyro bias
integrates in time and itself wanders in time). The trip's own track and its passes on road
segments share this (`track.track_bins`, `passes.drift_corrected_pass`).
"""

from __future__ import annotations

import functools

import numpy as np

from app.estimation.params import DriftParams
from app.estimation.robust import MAD_TO_SIGMA, mad_sigma

# weight of the light curvature term (per knot, relative to the data's total weight): it only
# keeps windows without anchors well posed
_CURVATURE_WEIGHT = 1e-3


def window_m(segment_length_m: float, anchor_x_m: np.ndarray, params: DriftParams) -> float:
    """Eq. 7: wind_drift = max(R_L / 3, max D_anch), bounded to [min_window_m, max_window_m]."""
    gaps = np.diff(np.sort(anchor_x_m)) if anchor_x_m.size > 1 else np.array([segment_length_m])
    w = max(segment_length_m * params.min_window_fraction, float(gaps.max()))
    return float(np.clip(w, params.min_window_m, params.max_window_m))


def fit_drift(
    x_m: np.ndarray,
    diff_deg: np.ndarray,
    x0_m: float,
    x1_m: float,
    window: float,
    weights: np.ndarray | None = None,
    slope_prior_deg_per_m: float = 0.005,
    anchor_sigma_deg: float = 0.4,
    huber_threshold_sigma: float = 1.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Continuous piecewise-linear least-squares fit of `diff_deg` at `x_m`.

    Parameters
    ----------
    x_m, diff_deg : (k,) anchor positions and gyro - anchor differences (deg).
    x0_m, x1_m : the span the drift covers; window : knot spacing (m), Eq. 7's wind_drift.
    weights : (k,) prior weights, or None.

    Returns (knots_m, values_deg). With one observation the drift is that constant.
    """
    n_int = max(int(np.ceil((x1_m - x0_m) / max(window, 1e-6))), 1)
    knots = np.linspace(x0_m, x1_m, n_int + 1)
    return knots, fit_drift_on_knots(
        x_m,
        diff_deg,
        knots,
        weights,
        slope_prior_deg_per_m,
        anchor_sigma_deg,
        huber_threshold_sigma,
    )


def fit_drift_on_knots(
    u: np.ndarray,
    diff_deg: np.ndarray,
    knots: np.ndarray,
    weights: np.ndarray | None = None,
    slope_prior_deg_per_unit: float = 0.005,
    anchor_sigma_deg: float = 0.4,
    huber_threshold_sigma: float = 1.5,
) -> np.ndarray:
    """The drift's values (deg) at `knots` (increasing, any spacing), linear between them.

    u, diff_deg : (k,) the anchors' abscissae (the knots' unit: metres of odometer, or seconds
    of moving time) and gyro - anchor differences (deg). The slope prior is per that unit.
    """
    n_k = knots.size
    if u.size == 1 or n_k < 2:
        return np.full(n_k, float(np.mean(diff_deg)))
    w = np.ones(u.size) if weights is None else weights
    j = np.clip(np.searchsorted(knots, u, side="right") - 1, 0, n_k - 2)
    h = np.diff(knots)
    uu = np.clip((u - knots[j]) / h[j], 0.0, 1.0)
    A = np.zeros((u.size, n_k))
    rows = np.arange(u.size)
    A[rows, j] = 1.0 - uu
    A[rows, j + 1] = uu
    # Prior: after the bias is re-measured at every stop the remaining gyro bias is small, so
    # the drift's slope is ~N(0, slope_prior). With anchors of noise anchor_sigma_deg that is a
    # ridge of weight (anchor_sigma / slope_prior)^2 / h_i^2 on each knot difference:
    # negligible for long, well-anchored windows, decisive for windows with few anchors (no
    # slope extrapolated from noise). A light curvature term smooths the rest.
    lam1 = (anchor_sigma_deg / slope_prior_deg_per_unit) ** 2 / (h * h)
    lam2 = _CURVATURE_WEIGHT * max(float(w.sum()), 1.0) / max(n_k, 1)
    ridge = _difference_ridge(lam1, lam2)
    c = np.zeros(n_k)
    for it in range(2):
        AtW = A.T * w
        c = np.linalg.solve(AtW @ A + ridge, AtW @ diff_deg)
        if it == 0:
            r = diff_deg - A @ c
            scale = _mad_sigma(r) + 1e-6
            huber = np.minimum(1.0, huber_threshold_sigma * scale / np.maximum(np.abs(r), 1e-12))
            w = w * huber
    return c


@functools.lru_cache(maxsize=64)
def _difference_matrices(n_k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(D1 (n_k - 1, n_k), D2^T D2 (n_k, n_k), 1e-9 I): the first and second difference
    matrices of `n_k` knot values, once per size (read-only)."""
    D1 = np.diff(np.eye(n_k), 1, axis=0)
    D2 = np.diff(np.eye(n_k), 2, axis=0) if n_k >= 3 else np.zeros((0, n_k))
    out = (D1, D2.T @ D2, 1e-9 * np.eye(n_k))
    for m in out:
        m.flags.writeable = False
    return out


def _difference_ridge(lam1: np.ndarray, lam2: float) -> np.ndarray:
    """(n_k, n_k) D1^T diag(lam1) D1 + lam2 D2^T D2 + 1e-9 I (lam1 (n_k - 1,) per interval)."""
    D1, D2tD2, eps = _difference_matrices(lam1.size + 1)
    return (D1.T * lam1) @ D1 + lam2 * D2tD2 + eps


def _median(x: np.ndarray) -> float:
    """`np.median` of a 1-D float array (the same order statistics and mean of the middle
    two; NaN if any is NaN), without its dispatch."""
    n = x.size
    half = n // 2
    kth = [half - 1, half, -1] if n % 2 == 0 else [half, -1]
    part = np.partition(x, kth)
    if np.isnan(part[-1]):
        return float("nan")
    if n % 2:
        return float(part[half])
    return float((part[half - 1] + part[half]) / 2.0)


def _mad_sigma(r: np.ndarray) -> float:
    """`robust.mad_sigma` of the (k,) residuals, by `_median` (the fit runs once per pass)."""
    if r.size == 0:
        return mad_sigma(r)
    return MAD_TO_SIGMA * _median(np.abs(r - _median(r)))


def refine_knots(knots: np.ndarray, max_step: float) -> np.ndarray:
    """(k',) `knots` (increasing) with knots added evenly inside every interval longer than
    `max_step` (same unit), so that none is; `max_step` <= 0 leaves them as they are.

    An interval (a, b) cut into k gets a + i (b - a) / k, i = 1 .. k - 1, and b: the points of
    ``np.linspace(a, b, k + 1)[1:]``, all intervals at once.
    """
    if max_step <= 0 or knots.size < 2:
        return knots
    gaps = np.diff(knots)
    k = np.maximum(np.ceil(gaps / max_step - 1e-9), 1.0).astype(np.int64)
    if np.all(k == 1):
        return knots.copy()
    interval = np.repeat(np.arange(gaps.size), k)
    i = np.arange(interval.size) - np.repeat(np.cumsum(k) - k, k) + 1  # 1 .. k per interval
    added = i.astype(float) * (gaps / k)[interval] + knots[interval]
    ends = i == k[interval]
    added[ends] = knots[1:][interval[ends]]
    return np.concatenate([knots[:1], added])


def correct_profile(
    profile_deg: np.ndarray,
    profile_x_m: np.ndarray,
    anchor_deg: np.ndarray,
    anchor_x_m: np.ndarray,
    gyro_at_anchor_deg: np.ndarray,
    segment_length_m: float,
    params: DriftParams,
    profile_clock_s: np.ndarray | None = None,
    anchor_clock_s: np.ndarray | None = None,
) -> np.ndarray | None:
    """Drift-correct a gyroscope profile against anchors (NaN anchors are ignored).

    Parameters
    ----------
    profile_deg : (n,) gyro grade on the profile grid at distances `profile_x_m`.
    anchor_deg : (m,) anchors at distances `anchor_x_m`; gyro_at_anchor_deg : (m,) the gyro
        profile averaged over the same anchor bins.
    profile_clock_s, anchor_clock_s : (n,), (m,) the moving time (s, the clock stopped while
        the gyro rate is zeroed at stops) of the profile and anchor bins, or None. With them
        the drift is linear in moving time between Eq. 7's knots (ours; `track.track_bins`):
        the gyro's residual bias integrates in time, so a car that creeps, stops briefly or
        turns slowly gathers more drift per metre than a Eq. 7 line in distance can follow;
        and the knots are no farther apart than `params.max_knot_s` of moving time, because the
        residual bias itself wanders in time between two stops (Eq. 7's 600 m are minutes at
        walking pace: a parking-lot loop, a ramp).
    Returns the corrected profile, or None without any usable anchor.
    """
    ok = np.isfinite(anchor_deg) & np.isfinite(gyro_at_anchor_deg)
    valid = np.isfinite(profile_deg)
    valid_x = profile_x_m[valid]
    if not ok.any() or valid_x.size == 0:
        return None
    xa = anchor_x_m[ok]
    d = gyro_at_anchor_deg[ok] - anchor_deg[ok]
    if xa.size < params.min_anchors:
        return profile_deg - float(np.mean(d))  # too few anchors for a slope: a level shift
    x0 = float(min(valid_x.min(), xa.min()))
    x1 = float(max(valid_x.max(), xa.max()))
    win = window_m(segment_length_m, xa, params)
    if profile_clock_s is not None and anchor_clock_s is not None:
        # Eq. 7's knots (every wind_drift metres), the drift linear in moving time between them
        clock_ok = valid & np.isfinite(profile_clock_s)
        ta = anchor_clock_s[ok]
        if clock_ok.sum() >= 2 and np.isfinite(ta).all():
            px = profile_x_m[clock_ok]
            pt = np.maximum.accumulate(profile_clock_s[clock_ok])
            n_int = max(int(np.ceil((x1 - x0) / max(win, 1e-6))), 1)
            knots_t = np.interp(np.linspace(x0, x1, n_int + 1), px, pt)
            knots_t[0] = min(knots_t[0], float(ta.min()))
            knots_t[-1] = max(knots_t[-1], float(ta.max()))
            knots_t = knots_t[np.concatenate(([True], np.diff(knots_t) > 1e-3))]
            knots_t = refine_knots(knots_t, params.max_knot_s)
            if knots_t.size >= 2:
                vals = fit_drift_on_knots(
                    ta,
                    d,
                    knots_t,
                    None,
                    params.slope_prior_deg_per_s,
                    params.anchor_sigma_deg,
                    params.huber_threshold_sigma,
                )
                t_prof = np.interp(profile_x_m, px, pt)
                return profile_deg - np.interp(t_prof, knots_t, vals)
    knots, vals = fit_drift(
        xa,
        d,
        x0,
        x1,
        win,
        None,
        params.slope_prior_deg_per_m,
        params.anchor_sigma_deg,
        params.huber_threshold_sigma,
    )
    drift = np.interp(profile_x_m, knots, vals)
    return profile_deg - drift
