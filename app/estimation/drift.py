"""Sec. 4.1.2: on-the-go drift correction of the gyroscope profile against anchor snapshots.

The paper fits least-squares lines to (gyro - anchors) in windows of
wind_drift = max(R_L / 3, max(D_anch)) (Eq. 7). Here the windowed lines are joined into one
continuous piecewise-linear drift with knots every wind_drift (a line per window whose ends
agree), fitted by least squares with a light curvature penalty that keeps windows without
anchors well posed, and one Huber reweighting against outlying anchors.
"""

from __future__ import annotations

import numpy as np

from app.estimation.params import DriftParams
from app.estimation.robust import mad_sigma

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
    if x_m.size == 1:
        return knots, np.full(knots.size, float(diff_deg[0]))
    w = np.ones(x_m.size) if weights is None else weights
    pos = np.clip((x_m - x0_m) / (knots[1] - knots[0]), 0.0, n_int - 1e-9)
    j = pos.astype(np.int64)
    u = pos - j
    n_k = knots.size
    A = np.zeros((x_m.size, n_k))
    rows = np.arange(x_m.size)
    A[rows, j] = 1.0 - u
    A[rows, j + 1] = u
    # Prior: after the bias is re-measured at every stop the remaining gyro bias is small, so
    # the drift's slope (deg per m) is ~N(0, slope_prior_deg_per_m). With anchors of noise
    # anchor_sigma_deg that is a ridge of weight (anchor_sigma / slope_prior)^2 / h^2 on each
    # knot difference: negligible for long, well-anchored windows, decisive for windows with
    # few anchors (no slope extrapolated from noise). A light curvature term smooths the rest.
    h = float(knots[1] - knots[0])
    D1 = np.diff(np.eye(n_k), 1, axis=0)
    D2 = np.diff(np.eye(n_k), 2, axis=0) if n_k >= 3 else np.zeros((0, n_k))
    lam1 = (anchor_sigma_deg / slope_prior_deg_per_m) ** 2 / (h * h)
    lam2 = _CURVATURE_WEIGHT * max(float(w.sum()), 1.0) / max(n_k, 1)
    c = np.zeros(n_k)
    for it in range(2):
        AtW = A.T * w
        M = AtW @ A + lam1 * (D1.T @ D1) + lam2 * (D2.T @ D2) + 1e-9 * np.eye(n_k)
        c = np.linalg.solve(M, AtW @ diff_deg)
        if it == 0:
            r = diff_deg - A @ c
            scale = mad_sigma(r) + 1e-6
            huber = np.minimum(1.0, huber_threshold_sigma * scale / np.maximum(np.abs(r), 1e-12))
            w = w * huber
    return knots, c


def correct_profile(
    profile_deg: np.ndarray,
    profile_x_m: np.ndarray,
    anchor_deg: np.ndarray,
    anchor_x_m: np.ndarray,
    gyro_at_anchor_deg: np.ndarray,
    segment_length_m: float,
    params: DriftParams,
) -> np.ndarray | None:
    """Drift-correct a gyroscope profile against anchors (NaN anchors are ignored).

    Parameters
    ----------
    profile_deg : (n,) gyro grade on the profile grid at distances `profile_x_m`.
    anchor_deg : (m,) anchors at distances `anchor_x_m`; gyro_at_anchor_deg : (m,) the gyro
        profile averaged over the same anchor bins.
    Returns the corrected profile, or None without any usable anchor.
    """
    ok = np.isfinite(anchor_deg) & np.isfinite(gyro_at_anchor_deg)
    valid_x = profile_x_m[np.isfinite(profile_deg)]
    if not ok.any() or valid_x.size == 0:
        return None
    xa = anchor_x_m[ok]
    d = gyro_at_anchor_deg[ok] - anchor_deg[ok]
    if xa.size < params.min_anchors:
        return profile_deg - float(np.mean(d))  # too few anchors for a slope: a level shift
    x0 = float(min(valid_x.min(), xa.min()))
    x1 = float(max(valid_x.max(), xa.max()))
    win = window_m(segment_length_m, xa, params)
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
