"""The fixed grids of the products (see `app.estimation.products`): binning samples, averaging
a fine grid over a coarse one, and the contract's profile points."""

from __future__ import annotations

import numpy as np


def bin_mean(
    index: np.ndarray, values: np.ndarray, n_bins: int, min_count: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Mean of `values` per integer bin `index` in [0, n_bins). Returns (mean with NaN, count)."""
    ok = (index >= 0) & (index < n_bins) & np.isfinite(values)
    cnt = np.bincount(index[ok], minlength=n_bins).astype(float)
    tot = np.bincount(index[ok], weights=values[ok], minlength=n_bins)
    mean = np.full(n_bins, np.nan)
    has = cnt >= max(min_count, 1)
    mean[has] = tot[has] / cnt[has]
    return mean, cnt


def bin_means_bridged(
    pos: np.ndarray, ok: np.ndarray, n_bins: int, *values: np.ndarray
) -> list[np.ndarray]:
    """`bin_mean` of each of `values` over the bins of `pos`, with the empty bins that two
    consecutive usable samples step over filled by linear interpolation between them.

    pos : (n,) sample positions in bin units (bin b covers [b, b + 1)), in sample order (the
    order the car drove them: increasing or decreasing). ok : (n,) usable samples. values :
    (n,) arrays. Returns one (n_bins,) array per value, NaN where no sample is and none was
    stepped over. A car at 25 m/s moves 0.5 m between samples at 50 Hz, so 0.2 m bins would
    otherwise be empty one in two; a gap in the usable samples (a stop's trim, a raw-stream
    gap) is not bridged, because only consecutive usable samples are.
    """
    idx = np.floor(pos).astype(np.int64)
    idx[~ok] = -1
    finite = [np.isfinite(v) for v in values]
    out: list[np.ndarray] = []
    counts = None
    if values and all(f.all() for f in finite):
        # every value known: the samples in range, and so the counts, are the same for all
        inside = np.flatnonzero((idx >= 0) & (idx < n_bins))
        bins_in = idx[inside]
        counts = np.bincount(bins_in, minlength=n_bins).astype(float)
        with np.errstate(invalid="ignore"):
            for v in values:
                # 0 / 0, NaN, in the bins without a sample
                out.append(np.bincount(bins_in, weights=v[inside], minlength=n_bins) / counts)
    else:
        for v in values:
            mean, cnt = bin_mean(idx, v, n_bins)
            counts = cnt if counts is None else counts
            out.append(mean)
    if counts is None or idx.size < 2:
        return out
    b0, b1 = idx[:-1], idx[1:]
    step = b1 - b0
    pair = ok[:-1] & ok[1:] & (np.abs(step) > 1)
    for f in finite:
        if not f.all():
            pair &= f[:-1] & f[1:]
    sel = np.flatnonzero(pair)
    if sel.size == 0:
        return out
    k = np.abs(step[sel]) - 1  # empty bins strictly between the pair's two bins
    rep = np.repeat(sel, k)
    within = np.arange(rep.size) - np.repeat(np.cumsum(k) - k, k) + 1
    bins = b0[rep] + np.sign(step[rep]) * within
    frac = (bins + 0.5 - pos[rep]) / (pos[rep + 1] - pos[rep])
    fill = (bins >= 0) & (bins < n_bins)
    fill[fill] = counts[bins[fill]] == 0
    bins, rep, frac = bins[fill], rep[fill], frac[fill]
    for mean, v in zip(out, values, strict=True):
        mean[bins] = v[rep] + frac * (v[rep + 1] - v[rep])
    return out


def coarse_mean(
    fine: np.ndarray, fine_i0: int, factor: int, coarse_i0: int, n_coarse: int
) -> np.ndarray:
    """Average a fine grid (starting at bin fine_i0) over the bins of a coarse grid: (n_coarse,)
    means of the finite fine bins in each coarse bin (fine bin i in coarse bin i // factor),
    NaN where none is."""
    # the fine bins that fall in the coarse grid: a slice, fine_i0 + k in
    # [coarse_i0 factor, (coarse_i0 + n_coarse) factor)
    k0 = max(coarse_i0 * factor - fine_i0, 0)
    k1 = min((coarse_i0 + n_coarse) * factor - fine_i0, fine.size)
    if k1 <= k0:
        return np.full(n_coarse, np.nan)
    part = fine[k0:k1]
    # the slice's coarse bins c0 .. c1 (grid positions) and how many fine bins each holds
    first, last = fine_i0 + k0, fine_i0 + k1 - 1
    c0, c1 = first // factor - coarse_i0, last // factor - coarse_i0
    cnt = np.zeros(n_coarse)
    cnt[c0 : c1 + 1] = factor
    cnt[c0] -= first % factor
    cnt[c1] -= factor - 1 - last % factor
    ci = np.repeat(np.arange(c0, c1 + 1), cnt[c0 : c1 + 1].astype(np.int64))
    ok = np.isfinite(part)
    if not ok.all():
        ci, part = ci[ok], part[ok]
        cnt = np.bincount(ci, minlength=n_coarse).astype(float)
    with np.errstate(invalid="ignore"):
        return np.bincount(ci, weights=part, minlength=n_coarse) / cnt  # 0 / 0 where empty


def profile_points(
    grade_bins: np.ndarray, bin_m: float, step_m: float, length_m: float
) -> np.ndarray:
    """Values at distances i * step_m (the contract's profile points) from bins of `bin_m`.

    The bins are first averaged over `step_m` (a moving mean), then interpolated at the points;
    points with no bin data within half a step stay NaN.
    """
    g = np.asarray(grade_bins, float)
    k = max(round(step_m / bin_m), 1)
    ok = np.isfinite(g)
    x = np.where(ok, g, 0.0)
    if k > 1:
        ker = np.ones(k)
        num = np.convolve(x, ker, mode="same")
        den = np.convolve(ok.astype(float), ker, mode="same")
    else:
        num, den = x, ok.astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        smooth = np.where(den > 0, num / np.maximum(den, 1e-12), np.nan)
    centres = (np.arange(g.size) + 0.5) * bin_m
    pts = np.arange(int(np.floor(length_m / step_m + 1e-9)) + 1) * step_m
    fin = np.isfinite(smooth)
    if not fin.any():
        return np.full(pts.size, np.nan)
    out = np.interp(pts, centres[fin], smooth[fin])
    # no extrapolation into unobserved stretches
    idx = np.clip(np.rint(pts / bin_m - 0.5).astype(np.int64), 0, g.size - 1)
    near = ndilate(fin, max(k // 2, 1))
    out[~near[idx]] = np.nan
    return out


def ndilate(mask: np.ndarray, r: int) -> np.ndarray:
    """Boolean dilation by r samples (no scipy needed for a 1-D mask)."""
    if r <= 0:
        return mask.copy()
    c = np.convolve(mask.astype(np.int64), np.ones(2 * r + 1, dtype=np.int64), mode="same")
    return c > 0
