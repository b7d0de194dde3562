"""Road grade from an elevation profile (Sec. 4.2 of the paper, Eq. 6)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from app.elevation.errors import DemError


def grade_from_elevation(
    distance_m: ArrayLike, elevation_m: ArrayLike, window_m: float
) -> np.ndarray:
    """Grade angle from elevation samples along a road.

    Eq. 6: ``theta = arcsin(E_D / D)``, with ``E_D`` the elevation gain over a distance ``D``.
    Here D is a window of ``window_m`` centred on each point; near the ends of the profile the
    window is cut to the profile (it shrinks, and stops being centred). The elevation at the
    window ends is interpolated linearly between samples. ``distance_m`` is the distance driven
    (along the slope), as the arcsine requires; for map (horizontal) distances the result
    overstates the angle by a factor 1/cos(theta), 0.2 % at 6 deg.

    Parameters
    ----------
    distance_m : (n,) array, strictly increasing, metres.
    elevation_m : (n,) array, metres; NaN where unknown.
    window_m : float, D in metres, > 0.

    Returns
    -------
    (n,) float64, degrees, positive uphill in the direction of increasing distance. NaN where
    the point's elevation, or the elevation at either window end, is NaN (samples strictly
    inside the window do not enter Eq. 6), and where |E_D| > D (no real angle: the
    elevations are inconsistent with the distances).
    """
    d = np.asarray(distance_m, dtype=np.float64)
    z = np.asarray(elevation_m, dtype=np.float64)
    if d.ndim != 1 or z.shape != d.shape:
        raise DemError(
            f"distance_m and elevation_m must be 1-D of one length, got {d.shape} and {z.shape}"
        )
    window = float(window_m)
    if not (np.isfinite(window) and window > 0):
        raise DemError(f"window_m must be a positive number of metres, got {window_m!r}")
    if d.size == 0:
        return np.zeros(0)
    if not np.isfinite(d).all():
        raise DemError("distance_m holds NaN or infinite values")
    if d.size > 1 and not np.all(np.diff(d) > 0):
        raise DemError("distance_m must be strictly increasing")
    lo = np.maximum(d - 0.5 * window, d[0])
    hi = np.minimum(d + 0.5 * window, d[-1])
    span = hi - lo
    gain = _interp(hi, d, z) - _interp(lo, d, z)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = gain / span
        theta = np.degrees(np.arcsin(ratio))
    theta[~np.isfinite(z) | ~(span > 0)] = np.nan
    return theta


def _interp(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """Linear interpolation that is NaN only when a sample it actually uses is NaN.

    np.interp at x == xp[j] still multiplies the (NaN) slope towards a void xp[j+1] by zero.
    """
    if xp.size == 1:
        return np.full(x.shape, fp[0])
    j = np.clip(np.searchsorted(xp, x, side="right") - 1, 0, xp.size - 2)
    f = (x - xp[j]) / (xp[j + 1] - xp[j])
    inner = fp[j] + f * (fp[j + 1] - fp[j])
    return np.where(f <= 0.0, fp[j], np.where(f >= 1.0, fp[j + 1], inner))
