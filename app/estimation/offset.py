"""Sec. 4.2: the offset of the anchor snapshots, and its correction from a DEM.

Anchors inherit a constant offset from the calibration (z_u measured on a sloped parking lot,
y_u measured under squat): Fig. 7a shows ~2 deg. The paper finds road stretches where the DEM's
grade has the same shape as the gyroscope's (similarity s = 1 / 2^var(P - Q) over windows of
d_sim, averaged over trips, above s_thresh) and takes offset = mean(A - G) there (Eq. 8).

`elevation_offset` goes further: the offset is one number per trip, and a DEM's elevation
*differences* over kilometres are far more accurate than its grades over tens of metres (metres
of error over kilometres of road). It integrates the trip's drift-corrected grade to an
elevation profile and fits its slope against the DEM's elevation (robust, weighted by the
shape similarity so that bridges and overpasses do not count).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from app.estimation.filters import moving_mean
from app.estimation.params import OffsetParams
from app.estimation.robust import TUKEY_C, mad_sigma
from app.geodesy import TrackPlane

if TYPE_CHECKING:
    from app.elevation import Dem
    from app.estimation.track import TrackBins


def similarity(
    dem_grade_deg: np.ndarray,
    gyro_grade_deg: np.ndarray,
    step_m: float,
    d_sim_m: float,
    min_coverage: float = 1.0 / 3.0,
) -> np.ndarray:
    """Shape similarity s = 1 / 2^var(P - Q) over centred windows of `d_sim_m` (Sec. 4.2).

    Inputs are (m,) on one grid of `step_m`; NaN where either is unknown. var is in deg^2; s is
    NaN where the window holds less than `min_coverage` of its samples.
    """
    return similarities([(dem_grade_deg, gyro_grade_deg)], step_m, d_sim_m, min_coverage)[0]


def similarities(
    pairs: list[tuple[np.ndarray, np.ndarray]],
    step_m: float,
    d_sim_m: float,
    min_coverage: float = 1.0 / 3.0,
) -> list[np.ndarray]:
    """`similarity` of each (dem_grade_deg, gyro_grade_deg) pair of (m_k,) arrays, one (m_k,)
    array each, computed for all of them at once.

    The pairs' differences are laid end to end with a window of unknown bins between them, so
    no window reaches from one into the next: each window's sum adds the same samples in the
    same order, and the zeros that stand for the unknown bins beyond a pair's ends, as one by
    one (the moving means of the count, the sum and the sum of squares side by side, too).
    """
    win = max(round(d_sim_m / step_m), 3)
    gap = np.full(win, np.nan)
    parts: list[np.ndarray] = []
    for dem, gyro in pairs:
        parts += [np.asarray(dem, dtype=float) - gyro, gap]
    if not parts:
        return []
    diff = np.concatenate(parts)
    ok = np.isfinite(diff)
    x = np.where(ok, diff, 0.0)
    means = moving_mean(np.column_stack([ok.astype(float), x, x * x]), win, mode="constant")
    cnt, m1, m2 = means[:, 0], means[:, 1], means[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = m1 / cnt
        var = np.clip(m2 / cnt - mean * mean, 0.0, None)
    s = np.power(2.0, -var)
    s[cnt < min_coverage] = np.nan
    out = []
    start = 0
    for dem, _ in pairs:
        out.append(s[start : start + len(dem)])
        start += len(dem) + win
    return out


def high_similarity_regions(
    sim: np.ndarray, step_m: float, params: OffsetParams
) -> list[tuple[int, int]]:
    """Runs of bins with similarity above s_thresh, at least `min_region_m` long: [start, end)."""
    hi = np.nan_to_num(sim, nan=0.0) > params.s_thresh
    d = np.diff(np.concatenate(([0], hi.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    min_bins = int(np.ceil(params.min_region_m / step_m))
    return [(int(a), int(b)) for a, b in zip(starts, ends, strict=True) if b - a >= min_bins]


def paper_offset(
    anchor_deg: np.ndarray, dem_grade_deg: np.ndarray, min_anchors: int = 3
) -> float | None:
    """Eq. 8, offset = mean(A - G) over the anchors of a high-similarity region.

    (The paper writes mean(diff(A - G)); the text defines the offset as the shift between the
    anchors and the DEM grade, i.e. the mean of their differences.) None with fewer than
    `min_anchors` anchors where the DEM is known.
    """
    ok = np.isfinite(anchor_deg) & np.isfinite(dem_grade_deg)
    if ok.sum() < min_anchors:
        return None
    return float(np.mean(anchor_deg[ok] - dem_grade_deg[ok]))


@dataclass
class ElevationFit:
    offset_deg: float
    used_m: float  # length of road that carried weight in the fit
    span_m: float  # distance between the first and last point used
    residual_m: float  # robust residual scale of elevation (m)


def elevation_offset(
    distance_m: np.ndarray,
    grade_deg: np.ndarray,
    dem_elevation_m: np.ndarray,
    weight: np.ndarray,
    step_m: float,
    params: OffsetParams,
    xy_m: np.ndarray | None = None,
) -> ElevationFit | None:
    """Fit the per-trip grade offset from the DEM's elevation along the trip.

    Parameters
    ----------
    distance_m : (n,) trip distance of each bin (uniform step `step_m`).
    grade_deg : (n,) the trip's drift-corrected grade (anchors not offset-corrected), NaN gaps.
    dem_elevation_m : (n,) DEM elevation at the bins' positions, NaN where void/outside.
    weight : (n,) in [0, 1] trust in the DEM at each bin (e.g. shape similarity).
    xy_m : (n, 2) positions in a metric plane; when given, the DEM's error is modelled as a
        spatially correlated field (`dem_error_sigma_m`, `dem_error_length_m`), so that places
        the trip passes twice see the same DEM error and it cancels (generalised least squares).

    Model: h(s) - E(s) = c_chain + b s + e, with h the integrated grade; a robust pass (Tukey
    biweight on a MAD scale) drops what the DEM gets wrong (bridges, overpasses, canopy), then
    b is estimated by GLS on the rest. The grade offset is b in degrees.
    """
    g = np.asarray(grade_deg, float)
    finite = np.isfinite(g)
    if finite.sum() < params.min_known_bins:
        return None
    # chains: runs of known grade; short holes are bridged by interpolation
    idx = np.arange(g.size)
    filled = g.copy()
    filled[~finite] = np.interp(idx[~finite], idx[finite], g[finite])
    hole = ~finite
    d = np.diff(np.concatenate(([0], hole.astype(np.int8), [0])))
    chain_break = np.zeros(g.size, dtype=bool)
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True):
        if (b - a) * step_m > params.chain_max_gap_m:
            chain_break[a:b] = True
    chain = np.cumsum(np.concatenate(([0], np.diff(chain_break.astype(np.int8)) == -1)))
    h = np.cumsum(np.sin(np.radians(filled))) * step_m
    use = ~chain_break & np.isfinite(dem_elevation_m) & (weight > 0)
    # a point every ~fit_step_m is plenty for an elevation fit against a 30 m DEM
    thin = max(round(params.fit_step_m / step_m), 1)
    use &= (np.arange(g.size) % thin) == 0
    if use.sum() < params.min_fit_points:
        return None
    s = distance_m[use]
    y = h[use] - dem_elevation_m[use]
    ch = chain[use]
    chains = np.unique(chain[~chain_break])
    ch_idx = np.searchsorted(chains, ch)
    w0 = np.clip(weight[use], 0.0, 1.0)
    # design: one intercept per chain and the common slope (per km, for conditioning)
    X = np.zeros((s.size, chains.size + 1))
    X[np.arange(s.size), ch_idx] = 1.0
    X[:, -1] = (s - s.mean()) / 1000.0
    w = w0.copy()
    beta = np.zeros(X.shape[1])
    scale = 1.0
    for _ in range(params.robust_iterations):
        sw = np.sqrt(w)
        beta, *_ = np.linalg.lstsq(X * sw[:, None], y * sw, rcond=None)
        r = y - X @ beta
        scale = max(mad_sigma(r[w > 0]), params.min_residual_scale_m)
        u = r / (TUKEY_C * scale)
        w = w0 * np.where(np.abs(u) < 1.0, (1 - u * u) ** 2, 0.0)
        if w.sum() < params.min_inliers:
            return None
    inlier = w > params.inlier_weight
    if inlier.sum() < params.min_inliers:
        return None
    slope = beta[-1] / 1000.0  # m per m
    if xy_m is not None:
        grid = ~chain_break & ((np.arange(g.size) % thin) == 0)
        Xc, yc, sc = _revisit_rows(distance_m, h, chain, chains, xy_m, grid, s.mean(), params)
        gls = _gls_slope(X[inlier], y[inlier], xy_m[use][inlier], w0[inlier], params, Xc, yc, sc)
        if gls is not None:
            slope = gls
    used = s[inlier]
    span = float(used.max() - used.min())
    if span < params.min_fit_span_m:
        return None
    off = float(np.degrees(np.arctan(slope)))
    if abs(off) > params.max_offset_deg:
        return None
    return ElevationFit(off, float(inlier.sum() * step_m * thin), span, scale)


# the cells a cell's pairs are looked for in (itself and half of its 8 neighbours: each pair of
# neighbouring cells once)
_HALF_NEIGHBOURS = ((0, 0), (0, 1), (1, -1), (1, 0), (1, 1))


def close_pairs(xy_m: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Every pair of points at most `radius_m` apart: (i, j) index arrays, i < j, in no
    particular order (the pairs of ``scipy.spatial.cKDTree(xy_m).query_pairs(radius_m)``).

    The points are hashed into square cells of `radius_m`, so a pair lies in one cell or in two
    neighbouring ones: the candidates are the points of each cell against those of the cell and
    of four of its neighbours, all of them at once with numpy (no tree, and no scipy.spatial,
    a quarter of a second to import). xy_m : (n, 2) finite metric coordinates.
    """
    n = xy_m.shape[0]
    if n < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    found_i, found_j = [], []
    order, chunks = _near_pair_chunks(xy_m, radius_m)
    for same_cell, pa, pb, _, _ in chunks:
        i, j = order[pa], order[pb]
        if same_cell:
            # one cell's points are in index order (a stable sort): i < j already
            found_i.append(i)
            found_j.append(j)
        else:
            found_i.append(np.minimum(i, j))
            found_j.append(np.maximum(i, j))
    return np.concatenate(found_i), np.concatenate(found_j)


def _near_pair_chunks(
    xy_m: np.ndarray, radius_m: float
) -> tuple[np.ndarray, Iterator[tuple[bool, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]]:
    """The pairs of `close_pairs` in chunks, one per neighbouring cell offset: (order, chunks),
    `order` (n,) the points in cell order and each chunk (same_cell, pa, pb, dx_m, dy_m): the
    pairs' positions in `order` (pa < pb within one cell) and their coordinate differences
    x[order[pa]] - x[order[pb]] (m). xy_m : (n, 2), n >= 2."""
    cell = np.floor(xy_m / radius_m).astype(np.int64)
    cx = cell[:, 0] - cell[:, 0].min()
    cy = cell[:, 1] - cell[:, 1].min() + 1  # a row of cells either side: no wrap-around
    rows = int(cy.max()) + 2
    cid = cx * rows + cy
    order = np.argsort(cid, kind="stable")
    cells, start, count = np.unique(cid[order], return_index=True, return_counts=True)
    # the coordinates in cell order: the candidates below are positions in `order`
    x_sorted, y_sorted = xy_m[order, 0], xy_m[order, 1]
    r2 = radius_m * radius_m

    def chunks() -> Iterator[tuple[bool, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        for dx, dy in _HALF_NEIGHBOURS:
            target = cells + dx * rows + dy
            pos = np.minimum(np.searchsorted(cells, target), cells.size - 1)
            hit = cells[pos] == target
            a, b = np.flatnonzero(hit), pos[hit]
            na, nb, sa, sb = count[a], count[b], start[a], start[b]
            # every point of cell a against every point of cell b (positions in `order`)
            first_a = np.cumsum(na) - na
            pa = np.repeat(sa - first_a, na) + np.arange(int(na.sum()))
            nb_a, sb_a = np.repeat(nb, na), np.repeat(sb, na)
            first_b = np.cumsum(nb_a) - nb_a
            total = int(nb_a.sum())
            pb = np.repeat(sb_a - first_b, nb_a) + np.arange(total)
            pa = np.repeat(pa, nb_a)
            same_cell = dx == 0 and dy == 0
            if same_cell:
                same = pa < pb
                pa, pb = pa[same], pb[same]
            ddx = x_sorted[pa] - x_sorted[pb]
            ddy = y_sorted[pa] - y_sorted[pb]
            near = np.flatnonzero(ddx * ddx + ddy * ddy <= r2)
            yield same_cell, pa[near], pb[near], ddx[near], ddy[near]

    return order, chunks()


def revisit_pairs(
    distance_m: np.ndarray, xy_m: np.ndarray, grid: np.ndarray, params: OffsetParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Loop closures: where the trip passes a place again, its elevation is the same. One pair
    per `revisit_step_m` of road, places within `revisit_radius_m`, at least
    `revisit_min_separation_m` of driving apart, among the `grid` points.

    Returns (first, second, sigma): index pairs (first earlier on the odometer) and the error of
    the integrated grade between them (m; it grows like sqrt(distance)).
    """
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    idx = np.flatnonzero(grid & np.isfinite(xy_m).all(axis=1))
    if idx.size < params.min_revisit_points:
        return empty
    # one pair per stretch of road: the closest match in each revisit_step_m of the first pass
    # (of equally close ones the lowest (first, second)), in the order of the stretches; the
    # closest by hypot(dx, dy) (m). A pair as close as that is within a few rounding errors of
    # the stretch's least squared distance, so each chunk of pairs keeps only those near the
    # least so far, and hypot is taken for those left near the least of all
    order, chunks = _near_pair_chunks(xy_m[idx], params.revisit_radius_m)
    obs = idx[order]  # the grid index of each position in cell order
    s_sorted = distance_m[obs]
    key0 = int(np.floor(np.min(distance_m[idx]) / params.revisit_step_m))
    n_keys = int(np.floor(np.max(distance_m[idx]) / params.revisit_step_m)) - key0 + 1
    least = np.full(n_keys, np.inf)  # least squared distance per stretch so far (m^2)
    kept: list[tuple[np.ndarray, ...]] = []
    tol = 1.0 + 1e-9
    for _, pa, pb, ddx, ddy in chunks:
        far = np.flatnonzero(np.abs(s_sorted[pa] - s_sorted[pb]) >= params.revisit_min_separation_m)
        i, j = obs[pa[far]], obs[pb[far]]
        # the first of a pair is its lower grid index
        first, second = np.minimum(i, j), np.maximum(i, j)
        key = np.floor(distance_m[first] / params.revisit_step_m).astype(np.int64) - key0
        pdx, pdy = ddx[far], ddy[far]
        d2 = pdx * pdx + pdy * pdy
        np.minimum.at(least, key, d2)
        near = np.flatnonzero(d2 <= least[key] * tol)
        kept.append((first[near], second[near], key[near], pdx[near], pdy[near], d2[near]))
    if not kept or sum(k[0].size for k in kept) == 0:
        return empty
    first, second, key, pdx, pdy, d2 = (np.concatenate(c) for c in zip(*kept, strict=True))
    near = np.flatnonzero(d2 <= least[key] * tol)
    first, second, key = first[near], second[near], key[near]
    # |x_first - x_second| (hypot ignores the differences' common sign)
    d = np.hypot(pdx[near], pdy[near])
    closest = np.full(n_keys, np.inf)
    np.minimum.at(closest, key, d)
    cand = np.flatnonzero(d == closest[key])
    cand = cand[np.lexsort((second[cand], first[cand], key[cand]))]
    keep = cand[np.concatenate(([True], np.diff(key[cand]) != 0))]
    first, second = first[keep], second[keep]
    sigma = np.maximum(
        params.closure_sigma_m_per_sqrt_m * np.sqrt(distance_m[second] - distance_m[first]),
        params.closure_min_sigma_m,
    )
    return first, second, sigma


def _revisit_rows(
    distance_m: np.ndarray,
    h: np.ndarray,
    chain: np.ndarray,
    chains: np.ndarray,
    xy_m: np.ndarray,
    grid: np.ndarray,
    s_mean: float,
    params: OffsetParams,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`revisit_pairs` as rows of the elevation fit: h(s1) - h(s2) = b (s1 - s2) without any
    DEM. Returns rows of the design (chain intercept differences, slope per km), observations
    and their standard deviations."""
    first, second, sigma = revisit_pairs(distance_m, xy_m, grid, params)
    n_cols = chains.size + 1
    X = np.zeros((first.size, n_cols))
    if first.size == 0:
        return X, np.zeros(0), np.zeros(0)
    rows = np.arange(first.size)
    X[rows, np.searchsorted(chains, chain[second])] += 1.0
    X[rows, np.searchsorted(chains, chain[first])] -= 1.0
    X[:, -1] = ((distance_m[second] - s_mean) - (distance_m[first] - s_mean)) / 1000.0
    return X, h[second] - h[first], sigma


def _gls_slope(
    X: np.ndarray,
    y: np.ndarray,
    xy: np.ndarray,
    w: np.ndarray,
    params: OffsetParams,
    Xc: np.ndarray | None = None,
    yc: np.ndarray | None = None,
    sc: np.ndarray | None = None,
) -> float | None:
    """Slope of the elevation fit by generalised least squares under a spatially correlated
    DEM error: Cov = sigma^2 exp(-d^2 / 2 L^2) + white / weight. Points are thinned to about
    `gls_points_per_length` per L along the trip to keep the system small. Loop-closure rows
    (Xc, yc, sc), independent of the DEM, are stacked under the whitened DEM rows."""
    spacing = np.hypot(*np.diff(xy, axis=0).T) if xy.shape[0] > 1 else np.ones(1)
    every_m = params.dem_error_length_m / params.gls_points_per_length
    step = max(round(every_m / max(float(np.median(spacing)), 1e-3)), 1)
    sel = np.arange(0, y.size, step)
    Xs, ys, ps, ws = X[sel], y[sel], xy[sel], np.maximum(w[sel], params.gls_min_weight)
    d2 = ((ps[:, None, :] - ps[None, :, :]) ** 2).sum(axis=-1)
    L = params.dem_error_length_m
    K = params.dem_error_sigma_m**2 * np.exp(-0.5 * d2 / (L * L))
    K[np.diag_indices_from(K)] += params.dem_white_sigma_m**2 / ws
    try:
        c = np.linalg.cholesky(K)
    except np.linalg.LinAlgError:
        return None
    Xw = np.linalg.solve(c, Xs)
    yw = np.linalg.solve(c, ys)
    if Xc is not None and yc is not None and sc is not None and yc.size:
        Xw = np.vstack([Xw, Xc / sc[:, None]])
        yw = np.concatenate([yw, yc / sc])
    keep = np.abs(Xw).sum(axis=0) > 0
    if not keep[-1] or yw.size < int(keep.sum()) + params.gls_min_redundancy:
        return None
    beta, *_ = np.linalg.lstsq(Xw[:, keep], yw, rcond=None)
    return float(beta[-1] / 1000.0)


def dem_along_track(
    track: TrackBins, lon_deg: np.ndarray, lat_deg: np.ndarray, dem: Dem, params: OffsetParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The DEM under the track's anchor grid: (elevation m, grade deg (Eq. 6), similarity to
    the gyro grade (Sec. 4.2)), each (m,), NaN where unknown."""
    from app.elevation import grade_from_elevation

    x2 = track.distance_2m
    elev = dem.elevation_m(lon_deg, lat_deg)
    dem_grade = grade_from_elevation(x2, elev, params.dem_grade_window_m)
    sim = similarity(
        dem_grade,
        track.grade_deg_2m,
        track.anchor_step_m,
        params.d_sim_m,
        params.min_similarity_coverage,
    )
    return elev, dem_grade, sim


def dem_weight(sim: np.ndarray, params: OffsetParams) -> np.ndarray:
    """Trust in the DEM per bin: 1 where its shape matches the gyro's (s >= s_thresh), else the
    similarity, at least `min_weight` (bridges and overpasses count little, never nothing)."""
    sim0 = np.nan_to_num(sim)
    return np.where(sim0 >= params.s_thresh, 1.0, np.maximum(params.min_weight, sim0))


def trip_offset(
    track: TrackBins,
    lon_deg: np.ndarray,
    lat_deg: np.ndarray,
    dem: Dem | None,
    params: OffsetParams,
    notes: list[str],
) -> tuple[float, str]:
    """The trip's offset (deg, in its direction of travel) and the method that gave it.

    Parameters
    ----------
    track : the trip's bins along its odometer (`app.estimation.track`), anchor grid of m bins.
    lon_deg, lat_deg : (m,) position of every anchor-grid bin.
    dem : None (or `method` "none"): no offset, "none".
    notes : reasons for a fallback are appended here.

    `method` "elevation" fits the trip's integrated grade against the DEM's elevation
    (`elevation_offset`) and falls back to Eq. 8 over the trip's high-similarity regions, as
    `method` "paper" does directly.
    """
    if dem is None or params.method == "none":
        if dem is None and params.method != "none":
            notes.append("no DEM: anchors are not offset-corrected (Sec. 4.2)")
        return 0.0, "none"
    x2 = track.distance_2m
    step = track.anchor_step_m
    elev, dem_grade, sim = dem_along_track(track, lon_deg, lat_deg, dem, params)
    if params.method == "elevation":
        weight = dem_weight(sim, params)
        xy = np.column_stack(TrackPlane.around(lon_deg, lat_deg).to_xy(lon_deg, lat_deg))
        fit = elevation_offset(x2, track.grade_deg_2m, elev, weight, step, params, xy_m=xy)
        if fit is not None:
            return fit.offset_deg, "elevation"
        notes.append("elevation offset fit not possible (too little usable road); using Eq. 8")
    regions = high_similarity_regions(sim, step, params)
    offs = [
        paper_offset(track.anchor_deg[a:b], dem_grade[a:b], params.min_region_anchors)
        for a, b in regions
    ]
    good = [(o, b - a) for o, (a, b) in zip(offs, regions, strict=True) if o is not None]
    if not good:
        notes.append("no high-similarity region between DEM and gyroscope: no offset correction")
        return 0.0, "none"
    o = float(np.average([g[0] for g in good], weights=[g[1] for g in good]))
    return o, "paper"
