"""The level fit's and the passes' shortcuts give what the plain computations give: the normal
equations against `np.linalg.lstsq`, the random field without its outliers against its own
factorisation, the hat integrals against the dense matrix, and the pass helpers (similarity,
knots, medians, binning, loop closures) against their one-by-one forms."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from app.estimation.drift import _median, refine_knots
from app.estimation.grid import bin_mean, bin_means_bridged, coarse_mean
from app.estimation.height import HeightProfile, _bin_rows, _Block, _least_squares
from app.estimation.offset import close_pairs, revisit_pairs, similarities, similarity
from app.estimation.params import HeightParams, OffsetParams


def _blocks(rng: np.random.Generator, p: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Row blocks of very different scales (as the fit's sources and priors are)."""
    out = []
    for n, scale in ((400, 1.0), (120, 30.0), (60, 1e-2), (p, 1e3)):
        X = rng.normal(size=(n, p)) * rng.uniform(0.1, 10.0, p) * scale
        out.append((X, X @ rng.normal(size=p) + rng.normal(size=n)))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_refined_normal_equations_give_lstsq(seed: int) -> None:
    rng = np.random.default_rng(seed)
    rows = _blocks(rng, 30)
    N = sum(X.T @ X for X, _ in rows)
    rhs = sum(X.T @ y for X, y in rows)
    X = np.vstack([r[0] for r in rows])
    y = np.concatenate([r[1] for r in rows])
    ref = np.linalg.lstsq(X, y, rcond=None)[0]
    np.testing.assert_allclose(_least_squares(rows, N, rhs), ref, rtol=1e-10, atol=1e-13)


def test_a_singular_system_falls_back_to_lstsq() -> None:
    rng = np.random.default_rng(3)
    rows = _blocks(rng, 8)
    rows = [(np.column_stack([X, np.zeros(X.shape[0])]), y) for X, y in rows]  # a free column
    N = sum(X.T @ X for X, _ in rows)
    rhs = sum(X.T @ y for X, y in rows)
    X = np.vstack([r[0] for r in rows])
    y = np.concatenate([r[1] for r in rows])
    np.testing.assert_array_equal(
        _least_squares(rows, N, rhs), np.linalg.lstsq(X, y, rcond=None)[0]
    )


@pytest.mark.parametrize("n_drop", [0, 1, 9, 40])
def test_a_field_without_its_outliers_whitens_as_its_own_factorisation(n_drop: int) -> None:
    rng = np.random.default_rng(n_drop)
    k, p = 160, 7
    s = np.cumsum(rng.uniform(30.0, 70.0, k))
    xy = np.column_stack([800 * np.cos(s / 800), 500 * np.sin(s / 400)])  # comes back: revisits
    X = rng.normal(size=(k, p))
    y = rng.normal(size=k) * 3.0
    sigma = rng.uniform(1.0, 4.0, k)
    block = _Block("dem", X, y, sigma, xy_m=xy, field_sigma_m=3.0, field_length_m=250.0)
    keep = np.ones(k, dtype=bool)
    keep[rng.choice(k, n_drop, replace=False)] = False
    block.whitened()  # the factorisation of all of them first, as in the fit's first round
    Xw, yw = block._whiten_field(keep)
    K = block.field_covariance()[np.ix_(keep, keep)] + np.diag(sigma[keep] ** 2)
    L = np.linalg.cholesky(K)
    Xr, yr = np.linalg.solve(L, X[keep]), np.linalg.solve(L, y[keep])
    np.testing.assert_allclose(Xw.T @ Xw, Xr.T @ Xr, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(Xw.T @ yw, Xr.T @ yr, rtol=1e-9, atol=1e-12)
    beta = rng.normal(size=p)
    np.testing.assert_allclose(
        np.sum((yw - Xw @ beta) ** 2), np.sum((yr - Xr @ beta) ** 2), rtol=1e-9
    )


def test_the_hat_integrals_are_the_dense_cumulative_sums() -> None:
    rng = np.random.default_rng(5)
    step = 2.0
    x = (np.arange(3000) + 0.5) * step
    grade = np.cumsum(rng.normal(0.0, 0.2, x.size))
    grade[700:760] = np.nan  # a hole bridged
    grade[2000:2400] = np.nan  # and one that breaks the chain
    params = HeightParams(drift_knot_m=500.0)
    prof = HeightProfile.from_grade(x, grade, step, params)
    assert prof is not None
    idx = np.arange(x.size)
    filled = np.interp(idx, idx[np.isfinite(grade)], grade[np.isfinite(grade)])
    cos = np.cos(np.radians(filled))
    spacing = prof.knots_m[1] - prof.knots_m[0]
    dense = np.column_stack(
        [
            np.cumsum(np.clip(1.0 - np.abs(x - kn) / spacing, 0, 1) * cos) * step
            for kn in prof.knots_m
        ]
    )
    np.testing.assert_allclose(prof.phi, dense, rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(prof.columns(idx)[:, 0], np.cumsum(cos) * step)


def test_many_similarities_at_once_are_each_ones() -> None:
    rng = np.random.default_rng(6)
    pairs = []
    for n in (5, 1, 80, 300, 49, 0, 120):
        dem, gyro = rng.normal(size=n), rng.normal(size=n) * 2.0
        dem[rng.uniform(size=n) < 0.2] = np.nan
        gyro[rng.uniform(size=n) < 0.1] = np.nan
        pairs.append((dem, gyro))
    together = similarities(pairs, 2.0, 100.0, 1.0 / 3.0)
    for (dem, gyro), s in zip(pairs, together, strict=True):
        np.testing.assert_array_equal(s, similarity(dem, gyro, 2.0, 100.0))
        if dem.size == 0:
            continue
        # against the formula itself: means over windows of 50 bins from i - 25, zeros beyond
        diff = dem - gyro
        ok = np.isfinite(diff)
        x = np.where(ok, diff, 0.0)

        def window_mean(v: np.ndarray) -> np.ndarray:
            return np.convolve(
                np.concatenate([np.zeros(25), v, np.zeros(24)]), np.ones(50) / 50, "valid"
            )

        cnt, m1, m2 = window_mean(ok.astype(float)), window_mean(x), window_mean(x * x)
        with np.errstate(invalid="ignore", divide="ignore"):
            var = np.clip(m2 / cnt - (m1 / cnt) ** 2, 0.0, None)
        ref = np.where(cnt < 1.0 / 3.0, np.nan, 2.0**-var)
        np.testing.assert_allclose(s, ref, rtol=1e-9, atol=1e-12)


def test_refined_knots_are_the_linspaces_of_each_interval() -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        knots = np.cumsum(rng.uniform(0.01, 60.0, rng.integers(2, 30)))
        max_step = float(rng.choice([0.0, 5.0, 20.0, 100.0]))
        if max_step <= 0:
            ref = knots
        else:
            parts = [knots[:1]]
            for a, b in itertools.pairwise(knots):
                k = max(int(np.ceil((b - a) / max_step - 1e-9)), 1)
                parts.append(np.linspace(a, b, k + 1)[1:])
            ref = np.concatenate(parts)
        np.testing.assert_array_equal(refine_knots(knots, max_step), ref)


def test_the_drift_median_is_numpys() -> None:
    rng = np.random.default_rng(8)
    for n in (1, 2, 3, 10, 11, 200):
        x = rng.normal(size=n)
        assert _median(x) == np.median(x)
        x[rng.integers(n)] = np.nan
        assert np.isnan(_median(x))


@pytest.mark.parametrize("with_nan", [False, True])
def test_bridged_bins_of_several_series_are_each_series_bins(with_nan: bool) -> None:
    rng = np.random.default_rng(9)
    pos = np.cumsum(rng.uniform(0.2, 3.0, 400)) - 3.0  # some before the first bin
    ok = rng.uniform(size=pos.size) < 0.9
    a, b = rng.normal(size=pos.size), rng.normal(size=pos.size)
    if with_nan:
        b[rng.uniform(size=pos.size) < 0.05] = np.nan
    ma, mb = bin_means_bridged(pos, ok, 500, a, b)
    idx = np.where(ok, np.floor(pos), -1).astype(np.int64)
    # the binned means where samples fall (the bridging only fills bins without any)
    for mean, v in ((ma, a), (mb, b)):
        ref, cnt = bin_mean(idx, v, 500)
        np.testing.assert_array_equal(mean[cnt > 0], ref[cnt > 0])


def test_binned_rows_of_increasing_times_are_numpys_unique_bins() -> None:
    rng = np.random.default_rng(10)
    t = np.cumsum(rng.uniform(0.05, 0.4, 500))
    v = rng.normal(size=t.size)
    tb, (vb,) = _bin_rows(t, [v], 2.0)
    k = np.floor((t - t[0]) / 2.0).astype(np.int64)
    _, inv, cnt = np.unique(k, return_inverse=True, return_counts=True)
    np.testing.assert_array_equal(tb, np.bincount(inv, weights=t) / cnt)
    np.testing.assert_array_equal(vb, np.bincount(inv, weights=v) / cnt)


@pytest.mark.parametrize("seed", [0, 1])
def test_loop_closures_are_the_closest_far_pair_of_each_stretch(seed: int) -> None:
    rng = np.random.default_rng(seed)
    s = np.arange(0.0, 9000.0, 2.0)  # three laps of a 3 km loop
    xy = np.column_stack([500 * np.cos(s / 477.5), 300 * np.sin(s / 477.5)])
    xy += rng.normal(0.0, 2.0, xy.shape)
    op = OffsetParams()
    grid = rng.uniform(size=s.size) < 0.7
    first, second, sigma = revisit_pairs(s, xy, grid, op)
    # the plain rule: every pair within the radius and far enough apart, the closest (by
    # hypot) in each revisit_step_m of the first, the lowest (first, second) of equals
    idx = np.flatnonzero(grid)
    i, j = close_pairs(xy[idx], op.revisit_radius_m)
    i, j = idx[i], idx[j]
    far = np.abs(s[i] - s[j]) >= op.revisit_min_separation_m
    i, j = i[far], j[far]
    key = np.floor(s[i] / op.revisit_step_m).astype(np.int64)
    d = np.hypot(xy[i, 0] - xy[j, 0], xy[i, 1] - xy[j, 1])
    best = {}
    for kk, dd, a, b in zip(key, d, i, j, strict=True):
        if kk not in best or (dd, a, b) < best[kk]:
            best[kk] = (dd, a, b)
    ref = [best[kk] for kk in sorted(best)]
    assert first.size == len(ref) > 0
    np.testing.assert_array_equal(first, [r[1] for r in ref])
    np.testing.assert_array_equal(second, [r[2] for r in ref])
    assert np.all(sigma >= op.closure_min_sigma_m)


@pytest.mark.parametrize("tau_s", [0.0, 30.0])
def test_normal_equations_updated_by_the_changed_rows_are_the_rows_own(tau_s: float) -> None:
    rng = np.random.default_rng(11)
    k, p = 500, 9
    t = np.cumsum(rng.uniform(0.5, 2.0, k))
    X, y = rng.normal(size=(k, p)), rng.normal(size=k)
    block = _Block("gnss", X, y, rng.uniform(1.0, 3.0, k), t_s=t, tau_s=tau_s)
    block.normal()
    for _ in range(4):  # outliers dropped, some back again, as the robust rounds do
        w = np.ones(k)
        w[rng.choice(k, 8, replace=False)] = 0.0
        w[[0, k - 1]] = rng.integers(0, 2, 2)  # the ends too
        assert block._changed_rows(block.w > 0, w > 0) is not None  # the update, not a new sum
        block.w = w
        G, g = block.normal()
        Xw, yw = block.whitened()
        np.testing.assert_allclose(G, Xw.T @ Xw, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(g, Xw.T @ yw, rtol=1e-12, atol=1e-10)


def test_coarse_means_are_the_means_of_their_fine_bins() -> None:
    rng = np.random.default_rng(12)
    for _ in range(300):
        n, factor = int(rng.integers(0, 60)), int(rng.integers(1, 11))
        fine = rng.normal(size=n)
        fine[rng.uniform(size=n) < rng.choice([0.0, 0.2])] = np.nan
        fine_i0, coarse_i0 = int(rng.integers(-20, 40)), int(rng.integers(-5, 10))
        n_coarse = int(rng.integers(0, 15))
        ref = np.full(n_coarse, np.nan)
        for c in range(n_coarse):
            k = np.arange(n)
            inside = ((fine_i0 + k) // factor == coarse_i0 + c) & np.isfinite(fine)
            if inside.any():
                ref[c] = np.bincount(np.zeros(inside.sum(), np.int64), weights=fine[inside])[0]
                ref[c] /= inside.sum()
        np.testing.assert_array_equal(coarse_mean(fine, fine_i0, factor, coarse_i0, n_coarse), ref)
