"""The trip's level and long-wavelength drift from every height source it has (Sec. 4.2, extended).

The paper corrects the anchors' constant offset from a DEM's grade (Eq. 8). An offset in grade is
a slope in height: a profile whose grade is off by c climbs c * s metres too much over s metres
of road. Every height source the trip carries measures that slope, each with its own error:

- the DEM: absolute heights with a spatially correlated error (SRTM: metres over hundreds of
  metres) and gross errors on bridges and under overpasses;
- GNSS altitude: unbiased over kilometres, metres of error correlated over a minute or two, an
  unknown constant (ellipsoid against MSL), outliers; weighted by the reported vertical accuracy;
- the barometer: height differences precise to a few centimetres over seconds, with an unknown
  constant, a weather drift of metres per hour, a cabin suction term kappa v^2 at speed (air
  rushing past the car lowers the cabin's pressure), a scale error from the air temperature.

`fit_level` fits one model to all of them. With h(s) the drift-corrected gyro profile integrated
along the odometer s (2 m grid, one free constant per chain of known grade),

    height_true(s) = h(s) + beta_chain - c * C(s) - sum_j d_j * Phi_j(s)

where C(s) = integral of cos(grade) (so that the offset c, in radians, enters exactly to first
order: sin(g - c) ~ sin g - c cos g), and d_j the remaining drift of the grade at knots every
`drift_knot_m` (hat functions phi_j, Phi_j their integrals; a N(0, drift_prior_deg) prior each,
and no mean: the offset is the mean).
Each source k observes

    y_k(t) = height_true(s(t)) + alpha_k + nuisance_k(t) + e_k(t),

with its error e_k whitened by its own error model (a first-order Gauss-Markov process in time
for GNSS and barometer, a Gaussian-kernel random field in space for the DEM). The nuisances of
the barometer are weather (linear in time), cabin suction (kappa v^2) and scale (mu h); each has
a prior from real drives (docs/simulator.md). Observations further than `outlier_sigma` of their
whole error from the fit are outliers and left out, and the fit repeated. Where the trip passes
a place twice, its height is the same (a loop closure row, as in `app.estimation.offset`).

The fit's weights all come from the error models: a trip with a DEM only is the elevation fit of
`app.estimation.offset` (the caller uses it unchanged); with a barometer the level and drift are
carried mostly by the barometer, with GNSS altitude mostly by its long-range trend.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from app.estimation.params import HeightParams, OffsetParams
from app.estimation.robust import mad_sigma

if TYPE_CHECKING:
    from app.trips.model import BarometerSeries, GpsSeries

# International Standard Atmosphere, troposphere: h = T0/L (1 - (p/p0)^(R L / g M))
ISA_T0_OVER_L_M = 44330.8
ISA_EXPONENT = 0.190263
ISA_P0_HPA = 1013.25


def pressure_to_height_m(pressure_hpa: np.ndarray) -> np.ndarray:
    """Barometric height (m) of pressure (hPa) in the International Standard Atmosphere."""
    return ISA_T0_OVER_L_M * (1.0 - np.power(np.asarray(pressure_hpa) / ISA_P0_HPA, ISA_EXPONENT))


@dataclass
class SourceReport:
    """What one height source contributed to the level.

    share : fraction of the offset's weight carried by this source (0..1; the sources and the
        priors sum to 1). n : observations used (after thinning/binning). residual_m : robust
    scale of its residuals (m). outliers : observations down-weighted to zero.
    """

    share: float
    n: int
    residual_m: float
    outliers: int = 0
    terms: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, float | int | dict[str, float]]:
        out: dict[str, float | int | dict[str, float]] = {
            "share": round(self.share, 3),
            "n": self.n,
            "residual_m": round(self.residual_m, 3),
            "outliers": self.outliers,
        }
        if self.terms:
            out["terms"] = {k: round(v, 5) for k, v in self.terms.items()}
        return out


@dataclass
class LevelFit:
    """The joint fit's result.

    offset_deg : c, subtract from the profile's grade (deg, direction of travel).
    offset_se_deg : its standard error (deg), from the whitened normal equations scaled by the
        fit's reduced chi-square when that exceeds 1.
    drift_x_m, drift_deg : (J,) knots and the remaining drift of the grade there (deg; subtract,
        linear between knots).
    sources : per source ("barometer", "gnss", "dem", "closures", "prior").
    """

    offset_deg: float
    offset_se_deg: float
    drift_x_m: np.ndarray
    drift_deg: np.ndarray
    sources: dict[str, SourceReport]

    def drift_at(self, x_m: np.ndarray) -> np.ndarray:
        """The drift (deg) at distances `x_m` (m), held constant beyond the end knots."""
        return np.interp(x_m, self.drift_x_m, self.drift_deg)

    @property
    def carried_by(self) -> str:
        """The sources with at least 10 % of the weight, heaviest first, joined by '+'."""
        ranked = sorted(
            ((r.share, k) for k, r in self.sources.items() if k != "prior"), reverse=True
        )
        names = [k for sh, k in ranked if sh >= 0.1]
        return "+".join(names) if names else "prior"


@dataclass
class HeightProfile:
    """The gyro profile as a height: what every source is compared with.

    On the 2 m grid of the track: x_m (m,) distance, h_m (m,) integrated grade, cos_m (m,)
    integral of cos(grade) (what the offset multiplies), chain (m,) chain index (-1 in a hole
    too long to bridge), knots_m (J,) the drift's knots. The integrals Phi_j (m) of the drift's
    hat functions are 0 before the stretch of grid where hat j is nonzero and constant after
    it, so only that stretch is kept: hat_lo (J,) its first grid index, hat_len (J,) its
    length, hat_start (J,) where in `hat_cum` (flat) a zero and then Phi_j over the stretch
    begin. `columns` gives the rows [C, Phi_0..J] at grid indices.
    """

    x_m: np.ndarray
    h_m: np.ndarray
    cos_m: np.ndarray
    chain: np.ndarray
    n_chains: int
    knots_m: np.ndarray
    hat_cum: np.ndarray
    hat_start: np.ndarray
    hat_lo: np.ndarray
    hat_len: np.ndarray

    @property
    def phi(self) -> np.ndarray:
        """(m, J) the Phi_j on the whole grid (m)."""
        return self.columns(np.arange(self.x_m.size))[:, 1:]

    def columns(self, index: np.ndarray) -> np.ndarray:
        """(n, 1 + J) rows [C, Phi_0..J] (m) at the (n,) grid indices `index`."""
        out = np.empty((index.size, 1 + self.hat_lo.size))
        out[:, 0] = self.cos_m[index]
        out[:, 1:] = self.hat_cum[self._hat_index(index)]
        return out

    def _hat_index(self, index: np.ndarray) -> np.ndarray:
        """(n, J) where in `hat_cum` Phi_j is at the (n,) grid indices `index`: the zero
        before hat j's stretch, Phi_j over it, its last value after."""
        within = index[:, None] - (self.hat_lo - 1)[None, :]
        np.clip(within, 0, self.hat_len[None, :], out=within)
        within += self.hat_start[None, :]
        return within

    @classmethod
    def from_grade(
        cls, x_m: np.ndarray, grade_deg: np.ndarray, step_m: float, params: HeightParams
    ) -> HeightProfile | None:
        g = np.asarray(grade_deg, float)
        finite = np.isfinite(g)
        if finite.sum() < 2:
            return None
        idx = np.arange(g.size)
        filled = g.copy()
        filled[~finite] = np.interp(idx[~finite], idx[finite], g[finite])
        # chains: long holes break the integrated profile (its constant is unknown after them)
        broken = np.zeros(g.size, dtype=bool)
        d = np.diff(np.concatenate(([0], (~finite).astype(np.int8), [0])))
        for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True):
            if (b - a) * step_m > params.chain_max_gap_m or a == 0 or b == g.size:
                broken[a:b] = True
        starts = np.concatenate(([True], broken[:-1])) & ~broken
        chain = np.cumsum(starts) - 1
        chain[broken] = -1
        rad = np.radians(filled)
        h = np.cumsum(np.sin(rad)) * step_m
        cos_rad = np.cos(rad)
        total = float(x_m[-1] + 0.5 * step_m)
        n_knots = max(int(np.ceil(total / params.drift_knot_m)), 1) + 1
        knots = np.linspace(0.0, total, n_knots)
        spacing = knots[1] - knots[0]
        # a hat is zero beyond one knot spacing of its knot, so its integral is 0 before that
        # stretch and constant after it: the cumulative sum over the stretch (with a zero
        # either side) is the cumulative sum over the whole grid, without the (m, J) matrix
        lo = np.clip(np.searchsorted(x_m, knots - spacing, side="left") - 1, 0, g.size)
        hi = np.clip(np.searchsorted(x_m, knots + spacing, side="right") + 1, 0, g.size)
        length = np.maximum(hi - lo, 0)
        pieces = []
        for j in range(n_knots):
            i0, i1 = int(lo[j]), int(hi[j])
            hat = np.clip(1.0 - np.abs(x_m[i0:i1] - knots[j]) / spacing, 0, 1)
            pieces += [np.zeros(1), np.cumsum(hat * cos_rad[i0:i1]) * step_m]
        hat_start = np.concatenate(([0], np.cumsum(length[:-1] + 1)))
        return cls(
            x_m,
            h,
            np.cumsum(cos_rad) * step_m,
            chain,
            int(chain.max()) + 1,
            knots,
            np.concatenate(pieces),
            hat_start,
            lo,
            length,
        )

    def height_at(self, s_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ok mask, h) at distances `s_m`: inside the grid and on a chain."""
        step = float(self.x_m[1] - self.x_m[0]) if self.x_m.size > 1 else 1.0
        i = np.clip(np.round((s_m - self.x_m[0]) / step).astype(np.int64), 0, self.x_m.size - 1)
        inside = (s_m >= self.x_m[0] - step) & (s_m <= self.x_m[-1] + step)
        return inside & (self.chain[i] >= 0), np.interp(s_m, self.x_m, self.h_m)

    def at(self, s_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Profile columns at distances `s_m`: (ok mask, h, chain, rows of [C, Phi_0..J])."""
        ok, h = self.height_at(s_m)
        step = float(self.x_m[1] - self.x_m[0]) if self.x_m.size > 1 else 1.0
        pos = np.clip((s_m - self.x_m[0]) / step, 0.0, self.x_m.size - 1.0)
        i0 = np.minimum(pos.astype(np.int64), max(self.x_m.size - 2, 0))
        f = np.clip(pos - i0, 0.0, 1.0)
        g = 1.0 - f
        i1 = np.minimum(i0 + 1, self.x_m.size - 1)
        # linear between grid points: row(i0) (1 - f) + row(i1) f
        cols = np.empty((s_m.size, 1 + self.hat_lo.size))
        cols[:, 0] = self.cos_m[i0] * g + self.cos_m[i1] * f
        # Phi_j at both points is its last value past hat j's stretch and 0 before it: those
        # for all knots at once, then the few knots whose stretch holds i0 or i1 (those j
        # with hi_j > i0 and lo_j <= i1, a run of them as lo and hi increase) by their values
        hi = self.hat_lo + self.hat_len
        last = self.hat_cum[self.hat_start + self.hat_len]
        ends = np.where(hi[None, :] <= i0[:, None], last[None, :], 0.0)
        phi = cols[:, 1:]
        np.multiply(ends, g[:, None], out=phi)
        ends *= f[:, None]
        phi += ends
        j_first = np.searchsorted(hi, i0, side="right")
        j_count = np.maximum(np.searchsorted(self.hat_lo, i1, side="right") - j_first, 0)
        row = np.repeat(np.arange(s_m.size), j_count)
        j = np.repeat(j_first - np.cumsum(j_count) + j_count, j_count) + np.arange(row.size)
        within0 = np.clip(i0[row] - self.hat_lo[j] + 1, 0, self.hat_len[j]) + self.hat_start[j]
        within1 = np.clip(i1[row] - self.hat_lo[j] + 1, 0, self.hat_len[j]) + self.hat_start[j]
        phi[row, j] = self.hat_cum[within0] * g[row] + self.hat_cum[within1] * f[row]
        chain = self.chain[np.clip(np.round(pos).astype(np.int64), 0, self.x_m.size - 1)]
        return ok, h, chain, cols


@dataclass
class _Block:
    """One source's rows before whitening: X (k, p) design, y (k,), and how to whiten them."""

    name: str
    X: np.ndarray
    y: np.ndarray
    sigma: np.ndarray  # (k,) 1-sigma of each observation's error (m)
    t_s: np.ndarray | None = None  # AR(1) whitening in time with tau_s
    tau_s: float = 0.0
    xy_m: np.ndarray | None = None  # random-field whitening in space
    field_sigma_m: float = 0.0
    field_length_m: float = 0.0
    robust: bool = True
    w: np.ndarray = field(default_factory=lambda: np.zeros(0))  # robust weights
    # the whitened rows of the last observations kept: (keep mask's bytes, X, y)
    _rows: tuple[bytes, np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    # their normal equations: (the whitened X they belong to, X^T X, X^T y, the keep mask and
    # the whitened y of those rows)
    _normal: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = field(
        default=None, repr=False
    )
    # the random field's covariance (k, k) between all the observations, once
    _field: np.ndarray | None = field(default=None, repr=False)
    # the field's whitening of all the observations, once: (L, L^-1 X, L^-1 y), L (k, k) the
    # Cholesky factor of their whole covariance
    _field_rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.w.size != self.y.size:
            self.w = np.ones(self.y.size)

    def whitened(self) -> tuple[np.ndarray, np.ndarray]:
        """Rows whose errors are independent with unit variance; outliers (w == 0) left out.

        Outliers are dropped rather than down-weighted: a softly down-weighted row would break
        the error model the whitening rests on (the next innovation of a Gauss-Markov error
        would carry the whole error at the weight of an innovation). The rows are kept while
        the same observations are (X, y and sigma do not change once the fit has started).

        A random-field block without some of its observations has one row per observation
        still: the rows of all of them with the dropped ones projected out (`_whiten_field`),
        whose normal equations and residual sum of squares are those of the kept ones.
        """
        keep = self.w > 0
        key = keep.tobytes()
        if self._rows is not None and self._rows[0] == key:
            return self._rows[1], self._rows[2]
        Xw, yw = self._whiten(keep)
        self._rows = (key, Xw, yw)
        return Xw, yw

    def normal(self) -> tuple[np.ndarray, np.ndarray]:
        """The normal equations of `whitened`'s rows: ((p, p) Xw^T Xw, (p,) Xw^T yw), kept
        with the rows (a block whose observations did not change adds the same again).

        After a robust round changed a few observations of a block whitened row by row (AR(1)
        or independent errors), only the rows that changed are taken out and put in: a row is
        the same while its observation and the one before it (the Gauss-Markov innovation's)
        are. The fit's solve refines against the rows themselves (`_least_squares`), so the
        update's rounding (of the order of eps |N|) does not reach the solution; the offset's
        standard error, from N, moves by that rounding only.
        """
        Xw, yw = self.whitened()
        cached = self._normal
        if cached is not None and cached[0] is Xw:
            return cached[1], cached[2]
        keep = self.w > 0
        G = g = None
        if cached is not None and self.xy_m is None:
            changed = self._changed_rows(cached[3], keep)
            if changed is not None:
                old, new = changed
                A, B = cached[0][old], Xw[new]
                G = cached[1] - A.T @ A + B.T @ B
                g = cached[2] - A.T @ cached[4][old] + B.T @ yw[new]
        if G is None or g is None:
            G, g = Xw.T @ Xw, Xw.T @ yw
        self._normal = (Xw, G, g, keep, yw)
        return G, g

    def _changed_rows(
        self, keep_before: np.ndarray, keep: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The rows (positions among the kept observations) of the whitening of `keep_before`
        that are not in that of `keep`, and of `keep` that were not in the other: a row stays
        while its observation stays and so does the kept one before it (for an AR(1) error;
        for independent errors its observation alone). None if they are a quarter of the
        rows or more (then a new X^T X is cheaper)."""

        def before(kept: np.ndarray) -> np.ndarray:
            # per observation: the kept observation before it (-1 for none), -2 where not kept
            idx = np.flatnonzero(kept)
            out = np.full(kept.size, -2, dtype=np.int64)
            sequential = self.t_s is not None and self.tau_s > 0 and idx.size >= 2
            out[idx] = np.concatenate(([-1], idx[:-1])) if sequential else -1
            return out

        prev_before, prev = before(keep_before), before(keep)
        idx_before, idx = np.flatnonzero(keep_before), np.flatnonzero(keep)
        old = np.flatnonzero(prev[idx_before] != prev_before[idx_before])
        new = np.flatnonzero(prev_before[idx] != prev[idx])
        if 4 * (old.size + new.size) > idx.size:
            return None
        return old, new

    def field_covariance(self) -> np.ndarray:
        """(k, k) squared-exponential covariance (m^2) of the field between the observations
        at `xy_m`, computed once (the robust rounds only drop rows of it)."""
        if self._field is None:
            assert self.xy_m is not None
            x, y = self.xy_m[:, 0], self.xy_m[:, 1]
            # sigma^2 exp(-0.5 d^2 / L^2), d^2 (m^2) the squared distance, in place
            cov = np.subtract.outer(x, x)
            cov *= cov
            dy = np.subtract.outer(y, y)
            dy *= dy
            cov += dy
            cov *= -0.5
            cov /= self.field_length_m**2
            np.exp(cov, out=cov)
            cov *= self.field_sigma_m**2
            self._field = cov
        return self._field

    def _whiten(self, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.xy_m is not None:
            return self._whiten_field(keep)
        sig = self.sigma[keep]
        Xs, ys = self.X[keep], self.y[keep] / sig
        Xs /= sig[:, None]  # the standardised rows (in the copy the mask made)
        if self.t_s is None or self.tau_s <= 0 or ys.size < 2:
            return Xs, ys
        # first-order Gauss-Markov error: e_i = rho e_(i-1) + sqrt(1 - rho^2) n_i (Kalman
        # innovations of the standardised error)
        rho = np.exp(-np.diff(self.t_s[keep]) / self.tau_s)
        scale = 1.0 / np.sqrt(1.0 - rho**2)
        # (Xs[1:] - rho Xs[:-1]) scale, without temporaries
        Xw = np.empty_like(Xs)
        Xw[0] = Xs[0]
        np.multiply(rho[:, None], Xs[:-1], out=Xw[1:])
        np.subtract(Xs[1:], Xw[1:], out=Xw[1:])
        Xw[1:] *= scale[:, None]
        yw = ys.copy()
        yw[1:] = (ys[1:] - rho * ys[:-1]) * scale
        return Xw, yw

    def _whiten_field(self, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The random field's whitening of the `keep` observations (generalised least squares
        under Cov = field + diag(sigma^2)).

        All of them: L^-1 X and L^-1 y, L the Cholesky factor of their covariance K (once).
        Without the few observations d: for vectors u, v over the kept ones,
        u^T (K_kk)^-1 v = (L^-1 u~)^T P (L^-1 v~), where u~ is u with zeros at d (the inverse
        of a principal block: (K_kk)^-1 = W_kk - W_kd (W_dd)^-1 W_dk with W = K^-1), and
        P = I - C (C^T C)^-1 C^T projects out C = L^-1 E_d, the whitened unit vectors of d. So
        the rows P (L^-1 X - C X_d), P (L^-1 y - C y_d), k of them, have the normal equations
        and residual sum of squares of the kept observations' own whitening, without a new
        factorisation of their covariance (O(k^2 |d|) rather than O(k^3)).
        """
        from scipy.linalg import solve_triangular

        drop = np.flatnonzero(~keep)
        if drop.size > keep.size // 4:
            # many dropped: the kept observations' own factorisation is cheaper
            K = self.field_covariance()[np.ix_(keep, keep)]
            K[np.diag_indices_from(K)] += self.sigma[keep] ** 2
            L = np.linalg.cholesky(K)
            return (
                solve_triangular(L, self.X[keep], lower=True, check_finite=False),
                solve_triangular(L, self.y[keep], lower=True, check_finite=False),
            )
        if self._field_rows is None:
            K = self.field_covariance().copy()
            K[np.diag_indices_from(K)] += self.sigma**2
            L = np.linalg.cholesky(K)
            self._field_rows = (
                L,
                solve_triangular(L, self.X, lower=True, check_finite=False),
                solve_triangular(L, self.y, lower=True, check_finite=False),
            )
        L, Xa, ya = self._field_rows
        if drop.size == 0:
            return Xa, ya
        unit = np.zeros((keep.size, drop.size))
        unit[drop, np.arange(drop.size)] = 1.0
        C = solve_triangular(L, unit, lower=True, check_finite=False)  # (k, |d|)
        Xt = Xa - C @ self.X[drop]
        yt = ya - C @ self.y[drop]
        Q = np.linalg.qr(C)[0]  # an orthonormal basis of C's columns, (k, |d|)
        Xt -= Q @ (Q.T @ Xt)
        yt -= Q @ (Q.T @ yt)
        return Xt, yt

    @property
    def total_sigma_m(self) -> np.ndarray:
        """Each observation's whole error (m): its own and the correlated field's."""
        return np.sqrt(self.sigma**2 + self.field_sigma_m**2)


class _Design:
    """Column bookkeeping of the joint model: offset, drift knots, chains, then named terms."""

    def __init__(self, profile: HeightProfile) -> None:
        self.profile = profile
        self.n_drift = profile.knots_m.size
        self.names: list[str] = []
        self.base = 1 + self.n_drift + max(profile.n_chains - 1, 0)

    def term(self, name: str) -> int:
        if name not in self.names:
            self.names.append(name)
        return self.base + self.names.index(name)

    @property
    def p(self) -> int:
        return self.base + len(self.names)

    def rows(self, s_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ok, h, X) for observations at distances s_m; X holds the profile's columns."""
        ok, h, chain, cols = self.profile.at(s_m)
        X = np.zeros((s_m.size, self.base))
        X[:, : 1 + self.n_drift] = -np.radians(1.0) * cols  # offset and drift in degrees
        c = chain >= 1
        X[np.flatnonzero(c), 1 + self.n_drift + chain[c] - 1] = 1.0
        return ok, h, X

    def widen(self, X: np.ndarray) -> np.ndarray:
        out = np.zeros((X.shape[0], self.p))
        out[:, : X.shape[1]] = X
        return out


def _bin_rows(
    t_s: np.ndarray, values: list[np.ndarray], bin_s: float
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Average (n,) samples into bins of `bin_s` seconds (times increasing): the mean time and
    the means of `values` of each bin that holds samples, in time order."""
    if bin_s <= 0:
        return t_s, values
    k = np.floor((t_s - t_s[0]) / bin_s).astype(np.int64)
    step = np.diff(k)
    if k.size and np.all(step >= 0):
        # the bins of increasing times are runs: their index counts the runs begun (what
        # np.unique's inverse is for sorted bins)
        inv = np.concatenate(([0], np.cumsum(step > 0)))
        cnt = np.bincount(inv)
    else:
        _, inv, cnt = np.unique(k, return_inverse=True, return_counts=True)
    out = [np.bincount(inv, weights=v, minlength=cnt.size) / cnt for v in [t_s, *values]]
    return out[0], out[1:]


def fit_level(
    x_m: np.ndarray,
    grade_deg: np.ndarray,
    step_m: float,
    timeline_t_s: np.ndarray,
    odometer_m: np.ndarray,
    speed_mps: np.ndarray,
    params: HeightParams,
    gps: GpsSeries | None = None,
    barometer: BarometerSeries | None = None,
    dem_elevation_m: np.ndarray | None = None,
    dem_weight: np.ndarray | None = None,
    xy_m: np.ndarray | None = None,
    offset_params: OffsetParams | None = None,
) -> LevelFit | None:
    """Joint level (offset) and drift fit of a trip's profile against its height sources.

    Parameters
    ----------
    x_m, grade_deg : (m,) the track's 2 m grid (odometer, m) and its drift-corrected grade
        (deg, NaN holes), no offset applied.
    timeline_t_s, odometer_m, speed_mps : (n,) the trip's uniform timeline, the distance
        travelled at each sample (m) and the speed (m/s): they place timed observations on s.
    gps : GNSS fixes; their `altitude_m` (and `vertical_accuracy_m`) are used where finite.
    barometer : pressure (hPa).
    dem_elevation_m, dem_weight : (m,) the DEM's elevation on the grid and the trust in it
        (0..1, e.g. the shape similarity); None without a DEM.
    xy_m : (m, 2) grid positions in a metric plane: the DEM's spatial error field and loop
        closures need them.

    Returns None when no source constrains the level (then the caller keeps its fallback).
    """
    profile = HeightProfile.from_grade(x_m, grade_deg, step_m, params)
    if profile is None or timeline_t_s.size < 2:
        return None
    design = _Design(profile)
    blocks: list[_Block] = []
    t0, t1 = float(timeline_t_s[0]), float(timeline_t_s[-1])

    def on_s(t: np.ndarray) -> np.ndarray:
        return np.interp(t, timeline_t_s, odometer_m)

    if gps is not None:
        b = _gnss_block(gps, on_s, t0, t1, design, params)
        if b is not None:
            blocks.append(b)
    if barometer is not None:
        b = _barometer_block(barometer, on_s, timeline_t_s, speed_mps, design, params)
        if b is not None:
            blocks.append(b)
    if not blocks:
        return None  # DEM-only trips keep the elevation fit of app.estimation.offset
    if dem_elevation_m is not None and dem_weight is not None:
        b = _dem_block(x_m, dem_elevation_m, dem_weight, xy_m, design, params, offset_params)
        if b is not None:
            blocks.append(b)
    if xy_m is not None and offset_params is not None:
        b = _closure_block(x_m, xy_m, design, offset_params)
        if b is not None:
            blocks.append(b)
    # every block was built with the columns known when it was made: widen to the final p
    for b in blocks:
        b.X = design.widen(b.X)
    # stage 1, the level: no drift (a drift free to trade against the offset made the offset
    # worse against a precise barometer: paper s1 Indiv-Prof AE90 0.25 -> 0.34)
    prior = _prior_rows(design, params, 1e-4)
    beta, N, rows = _solve(blocks, prior, params)
    # stage 2, the drift: the barometer alone resolves height over hundreds of metres; the
    # level and the sources' terms held at stage 1's
    drift = np.zeros(design.n_drift)
    if params.drift_prior_deg > 0 and any(b.name == "barometer" for b in blocks):
        held = _prior_rows(design, params, params.drift_prior_deg, hold=beta)
        baro = [b for b in blocks if b.name == "barometer"]
        drift = _solve(baro, held, params, robust=False)[0][1 : 1 + design.n_drift].copy()
    try:
        cov = np.linalg.inv(N)
    except np.linalg.LinAlgError:
        return None
    # the observations kept and the prior rows (a random field's rows stand for its kept ones)
    n_rows = sum(int(np.count_nonzero(b.w > 0)) for b in blocks) + prior[1].size
    dof = max(n_rows - design.p, 1)
    chi2 = sum(float(((yw - Xw @ beta) ** 2).sum()) for Xw, yw in rows) / dof
    a = cov[:, 0]
    var_c = float(a @ N @ a)
    sources: dict[str, SourceReport] = {}
    for b, (Xw, _) in zip(blocks, rows[:-1], strict=True):
        share = float(np.sum((Xw @ a) ** 2)) / max(var_c, 1e-300)
        r = b.y - b.X @ beta
        terms = {
            n: float(beta[design.base + i])
            for i, n in enumerate(design.names)
            if n[:4] == b.name[:4]
        }
        rep = SourceReport(
            share, int(b.y.size), mad_sigma(r) if r.size else 0.0, int((b.w == 0).sum()), terms
        )
        sources[b.name] = rep
    sources["prior"] = SourceReport(float(np.sum((prior[0] @ a) ** 2)) / max(var_c, 1e-300), 0, 0.0)
    se = float(np.sqrt(max(cov[0, 0], 0.0) * max(chi2, 1.0)))
    return LevelFit(float(beta[0]), se, profile.knots_m, drift, sources)


def _solve(
    blocks: list[_Block],
    prior: tuple[np.ndarray, np.ndarray],
    params: HeightParams,
    robust: bool = True,
) -> tuple[np.ndarray, np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """Whitened least squares over the blocks and prior rows, outliers dropped between rounds.

    Returns (beta (p,), the normal matrix X^T X (p, p) of all the whitened rows, the rows
    (Xw, yw) of each block and then of the prior) of the last round. A round adds the normal
    equations of the blocks (`_Block.normal`, kept while a block's observations are), so only
    the blocks that lost an outlier are whitened and multiplied again.
    """
    Xp, yp = prior
    prior_normal = (Xp.T @ Xp, Xp.T @ yp)
    for it in range(params.robust_iterations + 1):
        rows = [b.whitened() for b in blocks] + [prior]
        N, rhs = prior_normal[0].copy(), prior_normal[1].copy()
        for b in blocks:
            G, g = b.normal()
            N += G
            rhs += g
        beta = _least_squares(rows, N, rhs)
        if it == params.robust_iterations or not robust:
            break
        changed = False
        for b in blocks:
            if b.robust:
                r = b.y - b.X @ beta
                w = (np.abs(r) < params.outlier_sigma * b.total_sigma_m).astype(float)
                changed = changed or not np.array_equal(w, b.w)
                b.w = w
        if not changed:
            break  # the same rows again: the next rounds would solve the same system
    return beta, N, rows


# iterative refinement of the normal equations' solution: at most this many corrections, the
# last below _REFINE_ABS + _REFINE_REL |z| in every equilibrated unknown z (N scaled to a unit
# diagonal, where every unknown's standard error is 1 or more: 1e-9 of it, or 1e-11 of the
# unknown itself for the large ones a prior pins)
_REFINE_STEPS = 3
_REFINE_ABS = 1e-9
_REFINE_REL = 1e-11


def _least_squares(
    rows: list[tuple[np.ndarray, np.ndarray]], N: np.ndarray, rhs: np.ndarray
) -> np.ndarray:
    """The least-squares solution (p,) of the stacked rows [(X_k, y_k)], given their normal
    matrix N = sum X_k^T X_k (p, p) and rhs = sum X_k^T y_k (p,).

    The normal equations, equilibrated (unit diagonal) and solved by Cholesky, then refined
    against the rows' residuals, x += N^-1 X^T (y - X x) (semi-normal equations with iterative
    refinement: each correction shrinks the error by about cond(N) * eps, so two or three bring
    the solution to that of an orthogonal factorisation of the rows). Where N is not positive
    definite or the corrections do not settle, `np.linalg.lstsq` on the stacked rows (SVD;
    the minimum-norm solution of a rank-deficient system) as before.
    """
    from scipy.linalg import cho_factor, cho_solve

    d = np.sqrt(np.diag(N))
    if np.all(d > 0) and np.all(np.isfinite(N)):
        scale = 1.0 / d
        try:
            factor = cho_factor(N * scale[:, None] * scale[None, :], check_finite=False)
        except np.linalg.LinAlgError:
            factor = None
        if factor is not None:
            z = cho_solve(factor, rhs * scale, check_finite=False)
            for _ in range(_REFINE_STEPS):
                x = z * scale
                g = np.zeros_like(rhs)
                for X, y in rows:
                    g += X.T @ (y - X @ x)
                dz = cho_solve(factor, g * scale, check_finite=False)
                z = z + dz
                if np.all(np.abs(dz) <= _REFINE_ABS + _REFINE_REL * np.abs(z)):
                    return z * scale
    X = np.vstack([r[0] for r in rows])
    y = np.concatenate([r[1] for r in rows])
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    return beta


def _gnss_block(
    gps: GpsSeries,
    on_s: object,
    t0: float,
    t1: float,
    design: _Design,
    params: HeightParams,
) -> _Block | None:
    alt = gps.altitude_m
    keep = np.isfinite(alt) & (gps.t_s >= t0) & (gps.t_s <= t1)
    if keep.sum() < params.min_gnss_fixes:
        return None
    t = gps.t_s[keep]
    # thin to one fix per gnss_min_spacing_s (10 Hz receivers: the error is correlated anyway)
    sel = np.concatenate(([True], np.diff(np.floor((t - t[0]) / params.gnss_min_spacing_s)) > 0))
    t, alt_k = t[sel], alt[keep][sel]
    va = gps.vertical_accuracy_m[keep][sel]
    sigma = np.where(np.isfinite(va) & (va > 0), va, params.gnss_sigma_m)
    sigma = np.clip(sigma, params.gnss_min_sigma_m, params.gnss_max_sigma_m)
    s = on_s(t)  # type: ignore[operator]
    ok, h, X = design.rows(s)
    if ok.sum() < params.min_gnss_fixes:
        return None
    col = design.term("gnss_constant")
    X = design.widen(X[ok])
    X[:, col] = 1.0
    return _Block("gnss", X, alt_k[ok] - h[ok], sigma[ok], t_s=t[ok], tau_s=params.gnss_tau_s)


def _barometer_block(
    baro: BarometerSeries,
    on_s: object,
    timeline_t_s: np.ndarray,
    speed_mps: np.ndarray,
    design: _Design,
    params: HeightParams,
) -> _Block | None:
    t = baro.t_s
    inside = (t >= timeline_t_s[0]) & (t <= timeline_t_s[-1])
    if inside.sum() < params.min_barometer_samples:
        return None
    t = t[inside]
    height = pressure_to_height_m(baro.pressure_hpa[inside])
    s = on_s(t)  # type: ignore[operator]
    ok, h = design.profile.height_at(s)
    if ok.sum() < params.min_barometer_samples:
        return None
    t, s, height, h = t[ok], s[ok], height[ok], h[ok]
    v = np.interp(t, timeline_t_s, speed_mps)
    # bins of barometer_bin_s: the observation (barometric minus profile height) and the terms
    # averaged per sample; the profile's smooth columns (C, Phi) taken at the bin's mean s
    tb, (sb, yb, v2b, hb) = _bin_rows(t, [s, height - h, v * v, h], params.barometer_bin_s)
    if yb.size < 3:
        return None
    okb, _, X = design.rows(sb)
    tb, sb, yb, v2b, hb, X = tb[okb], sb[okb], yb[okb], v2b[okb], hb[okb], X[okb]
    if yb.size < 3:
        return None
    t_mid = 0.5 * (float(t[0]) + float(t[-1]))
    terms = {
        "baro_constant": np.ones(tb.size),
        "baro_weather_m_per_h": (tb - t_mid) / 3600.0,
        "baro_cabin_m_per_mps2": v2b,
        "baro_scale": hb - float(h.mean()),
    }
    cols = [design.term(name) for name in terms]
    X = design.widen(X)
    for col, values in zip(cols, terms.values(), strict=True):
        X[:, col] = values
    sigma = np.full(yb.size, params.barometer_sigma_m)
    return _Block("barometer", X, yb, sigma, t_s=tb, tau_s=params.barometer_tau_s)


def _dem_block(
    x_m: np.ndarray,
    elevation_m: np.ndarray,
    weight: np.ndarray,
    xy_m: np.ndarray | None,
    design: _Design,
    params: HeightParams,
    offset_params: OffsetParams | None,
) -> _Block | None:
    op = offset_params or OffsetParams()
    every = max(round(op.dem_error_length_m / op.gls_points_per_length / (x_m[1] - x_m[0])), 1)
    idx = np.arange(0, x_m.size, every)
    idx = idx[np.isfinite(elevation_m[idx]) & (weight[idx] > 0)]
    if idx.size < op.min_fit_points // 4:
        return None
    ok, h, X = design.rows(x_m[idx])
    idx, h, X = idx[ok], h[ok], X[ok]
    if idx.size < 3:
        return None
    col = design.term("dem_constant")
    X = design.widen(X)
    X[:, col] = 1.0
    sigma = op.dem_white_sigma_m / np.sqrt(np.maximum(weight[idx], op.gls_min_weight))
    return _Block(
        "dem",
        X,
        elevation_m[idx] - h,
        sigma,
        xy_m=None if xy_m is None else xy_m[idx],
        field_sigma_m=op.dem_error_sigma_m,
        field_length_m=op.dem_error_length_m,
    )


def _closure_block(
    x_m: np.ndarray, xy_m: np.ndarray, design: _Design, op: OffsetParams
) -> _Block | None:
    from app.estimation.offset import revisit_pairs

    first, second, sigma = revisit_pairs(x_m, xy_m, np.ones(x_m.size, dtype=bool), op)
    if first.size == 0:
        return None
    ok1, h1, X1 = design.rows(x_m[first])
    ok2, h2, X2 = design.rows(x_m[second])
    ok = ok1 & ok2
    if not ok.any():
        return None
    # height_true(s2) - height_true(s1) = 0
    return _Block("closures", design.widen(X2[ok] - X1[ok]), (h1 - h2)[ok], sigma[ok])


def _prior_rows(
    design: _Design, params: HeightParams, drift_prior_deg: float, hold: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Prior rows: offset, drift (no mean), the barometer's terms; with `hold`, every column
    but the drift's pinned to its value there (stage 2)."""
    rows: list[np.ndarray] = []
    values: list[float] = []

    def add(col: int, sigma: float, value: float = 0.0) -> None:
        r = np.zeros(design.p)
        r[col] = 1.0 / sigma
        rows.append(r)
        values.append(value / sigma)

    if hold is not None:
        drift_cols = set(range(1, 1 + design.n_drift))
        for col in range(design.p):
            if col not in drift_cols:
                add(col, 1e-6, float(hold[col]))
    else:
        add(0, params.offset_prior_deg)
    for j in range(design.n_drift):
        add(1 + j, drift_prior_deg)
    # the drift has no mean (the offset is the mean): without this the two would trade freely
    # against a precise source and the offset's standard error would only echo the prior
    if design.n_drift > 1:
        r = np.zeros(design.p)
        r[1 : 1 + design.n_drift] = 1.0 / (design.n_drift * 1e-4)
        rows.append(r)
        values.append(0.0)
    priors = {
        "baro_weather_m_per_h": params.barometer_weather_prior_m_per_h,
        "baro_cabin_m_per_mps2": params.barometer_cabin_prior_m_per_mps2,
        "baro_scale": params.barometer_scale_prior,
    }
    for name, sigma in priors.items():
        if name in design.names:
            add(design.base + design.names.index(name), sigma)
    return np.vstack(rows), np.array(values)


def pass_level_deg(
    grade_deg: np.ndarray,
    time_s: np.ndarray,
    step_m: float,
    barometer_t_s: np.ndarray,
    barometer_height_m: np.ndarray,
    params: HeightParams,
) -> tuple[float, float] | None:
    """One pass's own level from the barometer: the height it climbs against the height its
    grade integrates to.

    grade_deg, time_s : (n,) the pass's offset-corrected grade in its direction of travel (deg)
        and the time of each bin (s, trip clock), on a grid of `step_m`; NaN where unknown.
    barometer_t_s, barometer_height_m : the barometric height (m) with the trip fit's weather,
        cabin and scale terms removed, at increasing times (s; as every series of a trip).

    Model: b(t) - h(s(t)) = alpha - delta * s(t) + e, e the barometer's Gauss-Markov error;
    delta ~ N(0, pass_prior_deg). Returns (delta deg, its standard error) or None when the pass
    has too few barometer samples.
    """
    ok = np.isfinite(grade_deg) & np.isfinite(time_s)
    if ok.sum() < 10:
        return None
    order = np.argsort(time_s[ok])
    g = grade_deg[ok][order]
    t = time_s[ok][order]
    s = np.arange(g.size) * step_m
    h = np.cumsum(np.sin(np.radians(g))) * step_m
    # the samples within the pass's time span [t0, t1] (a slice of the increasing times)
    i0 = int(np.searchsorted(barometer_t_s, t[0], side="left"))
    i1 = int(np.searchsorted(barometer_t_s, t[-1], side="right"))
    tb = barometer_t_s[i0:i1]
    if tb.size < params.pass_min_barometer_samples:
        return None
    sb = np.interp(tb, t, s)
    if float(sb[-1] - sb[0]) < params.pass_min_length_m:
        return None
    y = barometer_height_m[i0:i1] - np.interp(tb, t, h)
    tb, (sb, y) = _bin_rows(tb, [sb, y], params.pass_barometer_bin_s)
    if tb.size < 2:
        return None
    X = np.column_stack([np.ones(tb.size), -np.radians(1.0) * sb])
    block = _Block(
        "barometer",
        X,
        y,
        np.full(tb.size, params.pass_barometer_sigma_m),
        t_s=tb,
        tau_s=params.pass_barometer_tau_s,
    )
    Xw, yw = block.whitened()
    # the whitened rows and the prior's row (0, 1 / pass_prior_deg) = 0, by their (2, 2)
    # normal equations
    N = Xw.T @ Xw
    N[1, 1] += (1.0 / params.pass_prior_deg) ** 2
    beta = np.linalg.solve(N, Xw.T @ yw)
    cov = np.linalg.inv(N)
    return float(beta[1]), float(np.sqrt(cov[1, 1]))


def slip_shrunk_level_deg(delta_deg: float, se_deg: float, params: HeightParams) -> float:
    """A pass's level change (deg) to apply, given the barometer's `delta_deg` +- `se_deg`.

    The trip's one offset holds for every pass unless the phone moved in its holder. So the
    pass's true level change is 0 with probability 1 - pi, or a slip ~ N(0, S^2) with
    probability pi (pi = `pass_slip_prior`, S = `pass_slip_sigma_deg`), and the barometer
    measures it with error N(0, s^2), s^2 = se^2 + m^2 (m = `pass_model_sigma_deg`: what the
    pass's few hundred metres cannot separate, cabin pressure and HVAC steps). Returns the
    posterior mean, P(slip | delta) * delta * S^2 / (S^2 + s^2): about 0 for the usual pass,
    about delta for a pass after a slip. With pi <= 0, `delta_deg` unchanged.
    """
    pi = params.pass_slip_prior
    if pi <= 0:
        return delta_deg
    big = params.pass_slip_sigma_deg**2
    s2 = se_deg**2 + params.pass_model_sigma_deg**2
    # log-likelihood ratio slip : no slip of the measured delta
    llr = 0.5 * np.log(s2 / (s2 + big)) + 0.5 * delta_deg**2 * (1.0 / s2 - 1.0 / (s2 + big))
    log_odds = float(np.log(pi / (1.0 - pi)) + llr)
    p_slip = 1.0 / (1.0 + np.exp(-np.clip(log_odds, -50.0, 50.0)))
    return p_slip * delta_deg * big / (big + s2)


def corrected_barometer_height(
    barometer: BarometerSeries,
    timeline_t_s: np.ndarray,
    speed_mps: np.ndarray,
    fit: LevelFit,
) -> tuple[np.ndarray, np.ndarray]:
    """The barometric height (m) at its own times without the trip fit's weather and cabin
    terms (the constant and scale do not change a short pass's slope)."""
    t = barometer.t_s
    h = pressure_to_height_m(barometer.pressure_hpa)
    terms = fit.sources["barometer"].terms if "barometer" in fit.sources else {}
    v = np.interp(t, timeline_t_s, speed_mps)
    t_mid = 0.5 * (float(t[0]) + float(t[-1]))
    h = h - terms.get("baro_weather_m_per_h", 0.0) * (t - t_mid) / 3600.0
    h = h - terms.get("baro_cabin_m_per_mps2", 0.0) * v * v
    return t, h
