"""From matched fixes to a position for every IMU sample, refined by the odometer.

The fixes of one Viterbi chain lie on one connected route: the matched segments plus the
segments of the shortest routes between them (a 1 Hz fix may skip a short segment). Along that
route each fix has a route coordinate ``S`` (metres from the entry of the first segment). The
odometer says how far the vehicle went between any two samples, so the vehicle's route
coordinate is ``g(odometer)`` with

    g(odo) = a + b * odo            (b near 1: the speed source's scale error)

locally; `fit_chain` estimates g robustly over the whole chain (b may drift slowly along it),
together with the slowly varying GNSS error, and every IMU sample then takes ``g`` of its
odometer value.

Fitting over the chain rather than per segment matters: GNSS error is correlated over tens of
seconds, so the fixes of one short segment share one along-track error of metres, which a
per-segment fit would keep. Over a chain whose road turns, the sideways offsets of the fixes
reveal that error (see `fit_chain`), and two drives over the same road agree to about a metre.
Because g is one continuous, non-decreasing function, consecutive segments hand over exactly
where g reaches the segment end, and no sample can belong to two passes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_solve_banded, cholesky_banded

from app.roads.network import RoadNetwork

_HUBER_K = 3.0  # residuals beyond 3 sigma of the white noise are down-weighted
_IRLS_ITERATIONS = 6
# Per fix interval, g may deviate from "previous value + slope * odometer step" by this much
# (odometer quantisation); it keeps the banded system well conditioned.
_G_STEP_SIGMA_M = 0.02
_PER_FIX = 4  # unknowns per fix: g, slope b, GNSS error east, north


@dataclass(frozen=True)
class ChainRoute:
    """The route of one chain and where its fixes are on it.

    Attributes
    ----------
    fixes : (n,) int, fix indices of the chain (consecutive).
    item_seg, item_dir : (m,) segment index and direction of each route item, in driving order.
    item_start_m : (m + 1,) route coordinate of each item's entry node; the last is the total.
    fix_route_m : (n,) route coordinate of each fix.
    fix_at_end : (n,) bool, the fix projects onto an end of its segment: its along-track
        position is censored there and its offset is not perpendicular, so the fit leaves it
        out (when at least two others remain).
    """

    fixes: np.ndarray
    item_seg: np.ndarray
    item_dir: np.ndarray
    item_start_m: np.ndarray
    fix_route_m: np.ndarray
    fix_at_end: np.ndarray


def chain_route(
    network: RoadNetwork,
    fixes: np.ndarray,
    seg: np.ndarray,
    direction: np.ndarray,
    travel_m: np.ndarray,
    same_item: np.ndarray,
    paths: list[list[tuple[int, int]]],
) -> ChainRoute:
    """Assemble the route of a chain.

    Parameters
    ----------
    network : RoadNetwork
    fixes : (n,) fix indices.
    seg, direction, travel_m : (n,) the matched state of each fix.
    same_item : (n - 1,) bool, fix k+1 is on the same item as fix k.
    paths : one list per False in ``same_item``: the segments between the two fixes.

    Returns
    -------
    ChainRoute
    """
    n = fixes.size
    breaks = np.flatnonzero(~same_item) + 1
    added = np.zeros(n, dtype=np.int64)
    items_seg = [int(seg[0])]
    items_dir = [int(direction[0])]
    for b, path in zip(breaks.tolist(), paths, strict=True):
        for s, d in path:
            items_seg.append(s)
            items_dir.append(d)
        items_seg.append(int(seg[b]))
        items_dir.append(int(direction[b]))
        added[b] = len(path) + 1
    item_of_fix = np.cumsum(added)
    item_seg = np.asarray(items_seg, dtype=np.int64)
    item_dir = np.asarray(items_dir, dtype=np.int8)
    lengths = network.length_m[item_seg]
    item_start = np.concatenate(([0.0], np.cumsum(lengths)))
    fix_route = item_start[item_of_fix] + travel_m
    seg_len = network.length_m[seg]
    at_end = (travel_m <= 1e-6) | (travel_m >= seg_len - 1e-6)
    return ChainRoute(fixes, item_seg, item_dir, item_start, fix_route, at_end)


@dataclass(frozen=True)
class OdometerMap:
    """Continuous piecewise-linear route coordinate as a function of the odometer.

    Attributes
    ----------
    knots_m : (m,) odometer at the knots, strictly increasing, m >= 2.
    values_m : (m,) route coordinate at the knots.
    """

    knots_m: np.ndarray
    values_m: np.ndarray

    def __call__(self, odometer_m: np.ndarray, *, is_sorted: bool = False) -> np.ndarray:
        """Route coordinate at odometer values; linear extrapolation beyond the knots.

        ``is_sorted`` (non-decreasing input, e.g. a trip's odometer) takes a faster path.
        """
        k, v = self.knots_m, self.values_m
        if is_sorted:
            # np.interp walks sorted input with a guess from the previous value; only the
            # values beyond the end knots need the extrapolation.
            out = np.interp(odometer_m, k, v)
            lo = int(np.searchsorted(odometer_m, k[0], side="left"))
            hi = int(np.searchsorted(odometer_m, k[-1], side="right"))
            out[:lo] = v[0] + (odometer_m[:lo] - k[0]) * (v[1] - v[0]) / (k[1] - k[0])
            out[hi:] = v[-1] + (odometer_m[hi:] - k[-1]) * (v[-1] - v[-2]) / (k[-1] - k[-2])
            return out
        i = np.clip(np.searchsorted(k, odometer_m, side="right") - 1, 0, k.size - 2)
        slope = np.diff(v) / np.diff(k)
        return v[i] + (odometer_m - k[i]) * slope[i]

    @property
    def slopes(self) -> np.ndarray:
        """(m - 1,) metres of route per metre of odometer between knots."""
        return np.diff(self.values_m) / np.diff(self.knots_m)


@dataclass(frozen=True)
class GnssErrorModel:
    """Priors of the chain fit.

    Attributes
    ----------
    correlated_sigma_m : std per axis of the slowly varying GNSS error (first-order
        Gauss-Markov).
    tau_s : its correlation time.
    white_sigma_m : std of the white part per axis (and of map geometry noise).
    lane_sigma_m : prior std of a constant sideways offset of the vehicle from the road
        centreline (driving in a lane).
    slope_sd : prior std of the odometer slope b around 1 at the chain start.
    slope_change_sd : std of the change of b over ``slope_change_per_m`` metres (random walk).
    slope_change_per_m : see above.
    """

    correlated_sigma_m: float
    tau_s: float
    white_sigma_m: float
    lane_sigma_m: float
    slope_sd: float
    slope_change_sd: float
    slope_change_per_m: float


class _Normal:
    """Normal equations of a banded least-squares problem plus one global unknown."""

    def __init__(self, n_unknown: int, bandwidth: int) -> None:
        self.u = bandwidth
        self.band = np.zeros((bandwidth + 1, n_unknown))  # upper form for cholesky_banded
        self.rhs = np.zeros(n_unknown)
        self.coupling = np.zeros(n_unknown)  # with the global unknown
        self.glob = 0.0
        self.glob_rhs = 0.0

    def add(
        self,
        cols: list[np.ndarray],
        coefs: list[np.ndarray | float],
        target: np.ndarray | float,
        weight: np.ndarray | float,
        glob_coef: np.ndarray | float = 0.0,
    ) -> None:
        """Rows ``sum_j coefs[j] * x[cols[j]] + glob_coef * x_glob = target`` with weight.

        ``cols`` must increase from entry to entry (same k); within one entry the indices are
        distinct, so plain fancy-index accumulation is exact.
        """
        for p, (cp, ap) in enumerate(zip(cols, coefs, strict=True)):
            self.rhs[cp] += weight * ap * target
            self.coupling[cp] += weight * ap * glob_coef
            for cq, aq in zip(cols[p:], coefs[p:], strict=True):
                self.band[self.u - (cq - cp), cq] += weight * ap * aq
        self.glob += float(np.sum(weight * glob_coef * glob_coef))
        self.glob_rhs += float(np.sum(weight * glob_coef * target))

    def copy(self) -> _Normal:
        """An independent copy (the rows added so far, to add more to)."""
        out = _Normal.__new__(_Normal)
        out.u = self.u
        out.band, out.rhs, out.coupling = self.band.copy(), self.rhs.copy(), self.coupling.copy()
        out.glob, out.glob_rhs = self.glob, self.glob_rhs
        return out

    def solve(self) -> tuple[np.ndarray, float]:
        """Solution of the banded unknowns and of the global one (Schur complement)."""
        chol = cholesky_banded(self.band)
        y = cho_solve_banded((chol, False), np.column_stack([self.coupling, self.rhs]))
        y_c, y_r = y[:, 0], y[:, 1]
        glob = (self.glob_rhs - self.coupling @ y_r) / (self.glob - self.coupling @ y_c)
        return y_r - y_c * glob, float(glob)


def fit_chain(
    odometer_m: np.ndarray,
    route_m: np.ndarray,
    offset_m: np.ndarray,
    tangent_xy: np.ndarray,
    t_s: np.ndarray,
    use: np.ndarray,
    model: GnssErrorModel,
) -> OdometerMap:
    """Joint robust fit of the odometer map and the correlated GNSS error of one chain.

    Each fix k is seen at route coordinate ``S_k`` and signed sideways offset ``o_k`` (left of
    the direction of travel positive) from its projection onto the route. With the vehicle truly
    at ``g_k = g(odo_k)`` and a GNSS error vector ``e_k`` (east, north), to first order

        S_k = g_k + e_k . h_k + white          (h_k: unit direction of travel)
        o_k = c + e_k . n_k + white            (n_k: unit left normal, c: lane offset)

    where the road turns, the sideways offsets measure error components that are along-track
    before or after the turn, so the along-track error (which the odometer alone cannot tell
    from a shift of g) is estimated instead of being absorbed into g. The priors are a state
    model over the fixes: ``g_(k+1) = g_k + b_k (odo_(k+1) - odo_k)``, the slope b a slow
    random walk starting near 1, e a first-order Gauss-Markov process (``tau_s``), c constant.
    The least-squares problem is banded (4 unknowns per fix, plus c), solved by banded Cholesky
    in O(n) and re-weighted (Huber) against mismatched fixes.

    Parameters
    ----------
    odometer_m, route_m, offset_m, t_s : (n,) per fix, odometer non-decreasing.
    tangent_xy : (n, 2) unit direction of travel at each fix's projection.
    use : (n,) bool, fixes whose projection is usable (not clipped at a segment end).
    model : GnssErrorModel

    Returns
    -------
    OdometerMap
    """
    n = odometer_m.size
    u = _PER_FIX  # g_k couples to g_(k+1), 4 columns on
    k = np.arange(n)
    col_g, col_b, col_x, col_y = (_PER_FIX * k + j for j in range(_PER_FIX))
    hx, hy = tangent_xy[:, 0], tangent_xy[:, 1]
    d_odo = np.diff(odometer_m)
    w_white = 1.0 / model.white_sigma_m**2
    s2 = model.correlated_sigma_m**2

    def prior_rows(eq: _Normal) -> None:
        # A vague prior on where the chain starts keeps the system definite even when few
        # fixes are usable.
        eq.add([col_g[:1]], [1.0], float(route_m[0]), 1e-6)
        eq.add([col_b[:1]], [1.0], 1.0, 1.0 / model.slope_sd**2)
        eq.add([col_x[:1]], [1.0], 0.0, 1.0 / s2)
        eq.add([col_y[:1]], [1.0], 0.0, 1.0 / s2)
        eq.glob += 1.0 / model.lane_sigma_m**2
        if n < 2:
            return
        a, b = k[:-1], k[1:]
        eq.add([col_g[a], col_b[a], col_g[b]], [-1.0, -d_odo, 1.0], 0.0, 1.0 / _G_STEP_SIGMA_M**2)
        var_b = model.slope_change_sd**2 * np.maximum(d_odo, 1e-3) / model.slope_change_per_m
        eq.add([col_b[a], col_b[b]], [-1.0, 1.0], 0.0, 1.0 / var_b)
        phi = np.exp(-np.diff(t_s) / model.tau_s)
        q = 1.0 / (s2 * np.maximum(1.0 - phi * phi, 1e-12))
        eq.add([col_x[a], col_x[b]], [-phi, 1.0], 0.0, q)
        eq.add([col_y[a], col_y[b]], [-phi, 1.0], 0.0, q)

    huber_a = np.ones(n)
    huber_c = np.ones(n)
    g = np.zeros(n)
    slope = np.ones(n)
    # the prior rows do not depend on the weights: added once, copied into every iteration
    prior = _Normal(_PER_FIX * n, u)
    prior_rows(prior)
    for _ in range(_IRLS_ITERATIONS):
        eq = prior.copy()
        wa = np.where(use, w_white * huber_a, 0.0)
        wc = np.where(use, w_white * huber_c, 0.0)
        eq.add([col_g, col_x, col_y], [1.0, hx, hy], route_m, wa)
        eq.add([col_x, col_y], [-hy, hx], offset_m, wc, glob_coef=1.0)
        x, lane = eq.solve()
        g_new = x[col_g]
        slope = x[col_b]
        ex, ey = x[col_x], x[col_y]
        res_a = (route_m - g_new - hx * ex - hy * ey) * np.sqrt(w_white)
        res_c = (offset_m - lane + hy * ex - hx * ey) * np.sqrt(w_white)
        huber_a = np.minimum(1.0, _HUBER_K / np.maximum(np.abs(res_a), 1e-12))
        huber_c = np.minimum(1.0, _HUBER_K / np.maximum(np.abs(res_c), 1e-12))
        converged = np.max(np.abs(g_new - g)) < 1e-3
        g = g_new
        if converged:
            break
    # Knots at the fixes; stationary fixes (same odometer) collapse to their last value.
    last = np.r_[np.diff(odometer_m) > 1e-9, True]
    knots = odometer_m[last]
    values = g[last]
    if knots.size < 2:  # one place: extend with the slope so that the map stays defined
        knots = np.array([knots[0], knots[0] + 1.0])
        values = np.array([values[0], values[0] + slope[-1]])
    return OdometerMap(knots, values)
