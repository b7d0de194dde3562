"""The few linear filters the estimator uses, computed as `scipy.signal` computes them.

Why not `scipy.signal` itself: in scipy 1.17 importing it costs 0.8-1.3 s (its array-API
decorators parse and rewrite every docstring at import, and it loads `scipy.stats`), more than
the per-trip stage of a ten-minute trip and more than half of what `roadgrade estimate` may
spend on an hour-long one. The estimator needs Butterworth designs of order 2, zero-phase
filtering of second-order sections, a causal 2nd-order filter with steady-state initial
conditions, the bilinear transform and an FFT cross-correlation: each is written here in numpy
with the same design equations and conventions as scipy.signal (`butter`, `sosfiltfilt`,
`sosfilt_zi`, `lfilter`, `lfilter_zi`, `bilinear`, `correlate`), and
`tests/test_scipy_equivalents.py` checks every one against scipy.signal (agreement to ~1e-12).

The second-order sections run in scipy.signal's own compiled loop (`_sosfilt`), its
extension module loaded from its file without the package's import (`_sos_kernel`: the loop
needs only numpy; `lfilter` of order 2 or less runs in it as one section). Where that private
loop cannot be loaded or no longer behaves as expected, and for higher orders, the recursions
run in LAPACK: an IIR filter y = (B / A) x over n samples is the banded lower triangular
system A y = B x (A Toeplitz with A's coefficients on its diagonals), solved by forward
substitution (`dtbtrs`), the same recursion as scipy's C loop in another order of the same
floating-point operations. Filtering is along axis 0 unless `axis` says otherwise.

That solve is 3-8x slower per sample than the compiled loop (an hour of 200 Hz IMU
data filtered zero-phase: ~0.45 s against ~0.14 s), so a process that lives long enough to
pay the import once (a Celery worker, the API's in-process worker, `roadgrade evaluate`)
calls `use_compiled_filters()` at start: from then on `lfilter`, `sosfilt` and `sosfiltfilt`
hand the recursion to scipy.signal (the same results to ~1e-12; the designs stay here).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

# scipy.signal, once `use_compiled_filters` has imported it; None: the LAPACK recursions
_signal: Any = None
# scipy.signal's compiled cascade of second-order sections (`_sosfilt`), loaded on first use
# without the package's import (`_sos_kernel`); False: not loadable, the LAPACK recursions
_kernel: Any = None

__all__ = [
    "bilinear",
    "butter",
    "correlate_full",
    "lfilter",
    "lfilter_zi",
    "sosfilt",
    "sosfilt_zi",
    "sosfiltfilt",
    "use_compiled_filters",
]


def use_compiled_filters() -> None:
    """Run the filters' recursions in scipy.signal's compiled loops from now on, in this
    process (imports scipy.signal: ~1 s once)."""
    global _signal
    import scipy.signal

    _signal = scipy.signal


def _butter_zpk(
    order: int, wn: float | tuple[float, float], btype: str
) -> tuple[np.ndarray, np.ndarray, float]:
    """Digital Butterworth zeros, poles and gain (scipy's `buttap`, `lp2*_zpk`, `bilinear_zpk`:
    the analog prototype, pre-warped with fs = 2, then the bilinear transform)."""
    m = np.arange(-order + 1, order, 2, dtype=np.float64)
    p = -np.exp(1j * np.pi * m / (2 * order))  # the middle value 0 gives an exactly real pole
    z = np.zeros(0, dtype=complex)
    k = 1.0
    fs = 2.0
    warped = 2 * fs * np.tan(np.pi * np.asarray(wn, dtype=np.float64) / fs)
    if btype == "low":
        wo = float(warped)
        z, p, k = z * wo, p * wo, k * wo ** (p.size - z.size)
    elif btype == "high":
        wo = float(warped)
        degree = p.size - z.size
        k = k * float(np.real(np.prod(-z) / np.prod(-p)))
        z, p = np.append(wo / z, np.zeros(degree)), wo / p
    elif btype == "band":
        bw = float(warped[1] - warped[0])
        wo = float(np.sqrt(warped[0] * warped[1]))
        degree = p.size - z.size
        z_lp, p_lp = z * bw / 2, p * bw / 2
        z_lp, p_lp = z_lp.astype(complex), p_lp.astype(complex)
        z = np.concatenate((z_lp + np.sqrt(z_lp**2 - wo**2), z_lp - np.sqrt(z_lp**2 - wo**2)))
        p = np.concatenate((p_lp + np.sqrt(p_lp**2 - wo**2), p_lp - np.sqrt(p_lp**2 - wo**2)))
        z = np.append(z, np.zeros(degree))
        k = k * bw**degree
    else:
        raise ValueError(f"btype must be 'low', 'high' or 'band', got {btype!r}")
    fs2 = 2.0 * fs
    degree = p.size - z.size
    z_z = (fs2 + z) / (fs2 - z)
    p_z = (fs2 + p) / (fs2 - p)
    z_z = np.append(z_z, -np.ones(degree))
    k_z = k * float(np.real(np.prod(fs2 - z) / np.prod(fs2 - p)))
    return z_z, p_z, k_z


def _pairs(roots: np.ndarray) -> list[np.ndarray]:
    """The roots in pairs with real polynomials: conjugate pairs, then the real roots by two."""
    tol = 1e-12
    upper = roots[roots.imag > tol]
    real = np.sort(roots[np.abs(roots.imag) <= tol].real)
    out = [np.array([r, np.conj(r)]) for r in upper]
    out += [real[i : i + 2].astype(complex) for i in range(0, real.size, 2)]
    return out


def butter(order: int, wn: float | tuple[float, float], btype: str = "low") -> np.ndarray:
    """Digital Butterworth filter as second-order sections, (n_sections, 6) [b0 b1 b2 1 a1 a2].

    Parameters
    ----------
    order : filter order (the band-pass has twice as many poles); the poles and zeros must
        pair into sections, so `order` is even unless `btype` is "band".
    wn : critical frequency as a fraction of the Nyquist frequency, 0 < wn < 1 (two for
        "band").
    btype : "low", "high" or "band".

    The same filter as ``scipy.signal.butter(order, wn, btype, output="sos")``; the sections
    may be factored and ordered differently (the filter they make together is the same).
    """
    w = np.atleast_1d(np.asarray(wn, dtype=np.float64))
    if np.any(w <= 0) or np.any(w >= 1):
        raise ValueError("digital filter critical frequencies must be 0 < wn < 1")
    z, p, k = _butter_zpk(order, wn, btype)
    zp, pp = _pairs(z), _pairs(p)
    if len(zp) != len(pp) or any(a.size != 2 for a in (*zp, *pp)):
        raise ValueError(f"an order-{order} {btype}-pass does not pair into 2nd-order sections")
    sos = np.zeros((len(pp), 6))
    for i, (zz, ps) in enumerate(zip(zp, pp, strict=True)):
        sos[i, :3] = np.real(np.poly(zz))
        sos[i, 3:] = np.real(np.poly(ps))
    sos[0, :3] *= k
    return sos


def _trim_front(c: np.ndarray) -> np.ndarray:
    """c (1-D) without its leading zeros (``np.trim_zeros(c, "f")``, a fifth of its time)."""
    if c.size and c[0] != 0:
        return c
    nonzero = np.flatnonzero(c)
    return c[nonzero[0] :] if nonzero.size else c[:0]


def _trim(c: np.ndarray) -> np.ndarray:
    """Coefficients (lowest degree first) without trailing zeros, at least one kept
    (``numpy.polynomial.polyutils.trimseq``)."""
    if c.size and c[-1] != 0:
        return c
    nonzero = np.flatnonzero(c)
    return c[: nonzero[-1] + 1] if nonzero.size else c[:1]


def _poly_mul(c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
    """Product of two polynomials, lowest degree first (``numpy.polynomial.polynomial.polymul``
    of trimmed series: one convolution)."""
    return _trim(np.convolve(_trim(c1), _trim(c2)))


def _poly_pow(c: np.ndarray, power: int) -> np.ndarray:
    """c ** power by repeated convolution (``numpy.polynomial.polynomial.polypow``)."""
    c = _trim(c)
    if power == 0:
        return np.ones(1)
    out = c
    for _ in range(power - 1):
        out = np.convolve(out, c)
    return out


def _poly_add(c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
    """Sum of two polynomials, lowest degree first (``numpy.polynomial.polynomial.polyadd``)."""
    long, short = (c1, c2) if c1.size > c2.size else (c2, c1)
    out = np.array(long, dtype=np.float64)
    out[: short.size] += short
    return _trim(out)


def bilinear(b_s: ArrayLike, a_s: ArrayLike, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """Digital (b, a), a[0] = 1, of the analog filter b_s(s) / a_s(s) by the bilinear transform
    at sample rate `fs` (Hz): ``scipy.signal.bilinear``'s polynomial arithmetic.

    s = 2 fs (z - 1) / (z + 1): with n the larger degree, the numerator is
    sum_q b_q (z + 1)^(n - q) (z - 1)^q (b_q the coefficient of s^q) and the denominator
    likewise, the factor 2 fs split between (z + 1) and (z - 1) (scipy's guard against
    overflow). Plain coefficient arrays and the same convolutions as ``numpy.polynomial``'s
    `Polynomial` arithmetic (the same results, without its per-operation overhead).
    """
    b = _trim_front(np.atleast_1d(np.asarray(b_s, dtype=np.float64)))
    a = _trim_front(np.atleast_1d(np.asarray(a_s, dtype=np.float64)))
    fac = np.sqrt(fs * 2)
    zp1 = np.array([1.0, 1.0]) / fac  # (1 + z) / sqrt(2 fs), lowest degree first
    zm1 = np.array([-1.0, 1.0]) * fac  # (z - 1) sqrt(2 fs)
    n = max(len(a), len(b)) - 1
    plus = [_poly_pow(zp1, n - q) for q in range(n + 1)]
    minus = [_poly_pow(zm1, q) for q in range(n + 1)]

    def transformed(coef: np.ndarray) -> np.ndarray:
        total = np.zeros(1)
        for q, c in enumerate(coef[::-1]):
            term = _poly_mul(_poly_mul(np.array([c]), plus[q]), minus[q])
            total = _poly_add(total, term)
        return total

    bz = transformed(b)[::-1].copy()
    az = _trim_front(transformed(a)[::-1])
    return bz / az[0], az / az[0]


def lfilter_zi(num: ArrayLike, den: ArrayLike) -> np.ndarray:
    """Initial state of the transposed direct form for the step response's steady state
    (``scipy.signal.lfilter_zi``): solves zi = A zi + B with A the companion matrix."""
    b = np.atleast_1d(np.asarray(num, dtype=np.float64))
    a = _trim_front(np.atleast_1d(np.asarray(den, dtype=np.float64)))
    if a[0] != 1.0:
        b, a = b / a[0], a / a[0]
    n = max(a.size, b.size)
    a = np.concatenate((a, np.zeros(n - a.size)))
    b = np.concatenate((b, np.zeros(n - b.size)))
    companion = np.zeros((n - 1, n - 1))
    companion[0] = -a[1:] / a[0]
    companion[np.arange(1, n - 1), np.arange(n - 2)] = 1.0
    i_minus_a = np.eye(n - 1) - companion.T
    return np.linalg.solve(i_minus_a, b[1:] - a[1:] * b[0])


def sosfilt_zi(sos: np.ndarray) -> np.ndarray:
    """(n_sections, 2) initial states for a cascade's step-response steady state
    (``scipy.signal.sosfilt_zi``)."""
    zi = np.empty((sos.shape[0], 2))
    scale = 1.0
    for s in range(sos.shape[0]):
        b, a = sos[s, :3], sos[s, 3:]
        zi[s] = scale * lfilter_zi(b, a)
        scale *= b.sum() / a.sum()
    return zi


def _recursion(b: np.ndarray, a: np.ndarray, x: np.ndarray, zi: np.ndarray | None) -> np.ndarray:
    """Causal IIR filter (a[0] = 1) of the columns of x (n, m); zi (p, m) the transposed
    direct form's initial state (p = len(a) - 1, b and a of one length) or None (zero).

    With the state, y[i] = sum_j b_j x[i - j] - sum_j a_j y[i - j] + zi[i] for i < p: the
    right-hand side gets the state, and the recursion is the triangular solve A y = r.
    """
    n = x.shape[0]
    p = a.size - 1
    r = b[0] * x
    if n == 0:
        return r
    for j in range(1, b.size):
        r[j:] += b[j] * x[:-j]
    if zi is not None:
        r[:p] += zi[: min(p, n)]
    if p == 0:
        return r
    # lower band storage, band[i - j, j] = A[i, j] = a[i - j]; Fortran order, as LAPACK wants
    # it (a C-ordered band would be transposed into a copy on every call: twice the time)
    band = np.empty((p + 1, n), order="F")
    band[:] = a[:, None]
    # imported here: scipy.linalg's package import (~0.3 s, scipy 1.17) is not paid where the
    # recursions run in the compiled loop, e.g. by `roadgrade estimate`'s trip reader
    from scipy.linalg.lapack import dtbtrs

    y, info = dtbtrs(band, r, uplo="L", overwrite_b=1)
    if info != 0:  # pragma: no cover - the diagonal is a[0] = 1
        raise np.linalg.LinAlgError(f"dtbtrs failed (info {info})")
    return y


def _sos_kernel() -> Any:
    """scipy.signal's compiled second-order-section loop (``scipy.signal._sosfilt._sosfilt``,
    what `scipy.signal.sosfilt` calls), or None.

    The extension module is loaded from its file on its own: importing it the usual way runs
    `scipy.signal`'s package import first, the ~1 s this module exists to avoid; the loop
    itself needs only numpy. It is scipy's private function: when it is missing or its
    calling convention changed (checked on a tiny known filter on first use), None, and the
    recursions run in LAPACK. `tests/test_scipy_equivalents.py` checks both paths.
    """
    global _kernel
    if _kernel is None:
        _kernel = False
        try:
            import importlib.machinery
            import importlib.util
            import sys
            from pathlib import Path

            import scipy

            name = "scipy.signal._sosfilt"
            module = sys.modules.get(name)
            if module is None:
                folder = Path(scipy.__file__).parent / "signal"
                for suffix in importlib.machinery.EXTENSION_SUFFIXES:
                    if (folder / f"_sosfilt{suffix}").is_file():
                        spec = importlib.util.spec_from_file_location(
                            name, folder / f"_sosfilt{suffix}"
                        )
                        break
                else:
                    return None
                assert spec is not None and spec.loader is not None
                module = importlib.util.module_from_spec(spec)
                spec.loader.exec_module(module)
            kernel = module._sosfilt
            # y = x + 0.5 y[-1] on [1, 0, 0] with a zero state: [1, 0.5, 0.25]
            x = np.array([[1.0, 0.0, 0.0]])
            kernel(np.array([[1.0, 0.0, 0.0, 1.0, -0.5, 0.0]]), x, np.zeros((1, 1, 2)))
            if np.allclose(x, [[1.0, 0.5, 0.25]], rtol=0, atol=1e-15):
                _kernel = kernel
        except Exception:  # any failure to load or run it: the LAPACK path
            _kernel = False
    return _kernel or None


def _cascade(sos: np.ndarray, cols: np.ndarray, states: np.ndarray | None) -> np.ndarray:
    """The second-order sections `sos` (n_sections, 6) run in turn over the columns of
    `cols` (n, m); states (n_sections, 2, m) each section's initial state (transposed direct
    form, as `_recursion`) or None (zero). Returns (n, m)."""
    kernel = _sos_kernel()
    if kernel is None:
        y = cols
        for s in range(sos.shape[0]):
            y = _recursion(sos[s, :3], sos[s, 3:], y, None if states is None else states[s])
        return y
    x = np.array(cols.T, order="C")  # (m, n), a copy: the loop filters it in place
    zi = np.zeros((x.shape[0], sos.shape[0], 2))
    if states is not None:
        zi[:] = np.transpose(states, (2, 0, 1))
    kernel(np.ascontiguousarray(sos, dtype=np.float64), x, zi)
    return x.T


def _as_columns(x: np.ndarray, axis: int) -> tuple[np.ndarray, tuple[int, ...]]:
    """x with `axis` first and the rest flattened into Fortran-ordered columns (n, m)."""
    moved = np.moveaxis(np.asarray(x, dtype=np.float64), axis, 0)
    return np.asfortranarray(moved.reshape(moved.shape[0], math.prod(moved.shape[1:]))), moved.shape


def _from_columns(y: np.ndarray, shape: tuple[int, ...], axis: int) -> np.ndarray:
    return np.ascontiguousarray(np.moveaxis(y.reshape(shape), 0, axis))


def _normalised(num: ArrayLike, den: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    b = np.atleast_1d(np.asarray(num, dtype=np.float64))
    a = _trim_front(np.atleast_1d(np.asarray(den, dtype=np.float64)))
    n = max(a.size, b.size)
    b = np.concatenate((b, np.zeros(n - b.size))) / a[0]
    a = np.concatenate((a, np.zeros(n - a.size))) / a[0]
    return b, a


def lfilter(
    num: ArrayLike,
    den: ArrayLike,
    x: np.ndarray,
    axis: int = -1,
    zi: np.ndarray | None = None,
) -> np.ndarray:
    """Causal IIR filter num / den of x along `axis` (``scipy.signal.lfilter(b, a, ...)``;
    the final state is not returned). zi : initial state shaped like x with `axis` of length
    max(len(num), len(den)) - 1, or None for zero."""
    b, a = _normalised(num, den)
    if _signal is not None:
        x = np.asarray(x, dtype=np.float64)
        if zi is None:
            return np.asarray(_signal.lfilter(b, a, x, axis=axis))
        state = np.broadcast_to(zi, _state_shape(x.shape, axis, a.size - 1))
        return np.asarray(_signal.lfilter(b, a, x, axis=axis, zi=state)[0])
    x = np.asarray(x, dtype=np.float64)
    p = a.size - 1
    kernel = _sos_kernel() if 1 < a.size <= 3 else None
    if kernel is not None and x.ndim and x.size and axis % x.ndim == x.ndim - 1:
        # along the last axis: the rows copied once, C-ordered, and filtered in place there
        # as one second-order section (`_cascade`'s sums without its transposes)
        section = np.zeros((1, 6))
        section[0, : b.size], section[0, 3 : 3 + a.size] = b, a
        rows = np.array(x, order="C").reshape(-1, x.shape[-1])
        row_states = np.zeros((rows.shape[0], 1, 2))
        if zi is not None:
            row_states[:, 0, :p] = np.broadcast_to(zi, _state_shape(x.shape, axis, p)).reshape(
                -1, p
            )
        kernel(section, rows, row_states)
        return rows.reshape(x.shape)
    cols, shape = _as_columns(x, axis)
    z = None
    if zi is not None:
        z, _ = _as_columns(np.broadcast_to(zi, _state_shape(x.shape, axis, p)), axis)
    if kernel is not None:
        # one second-order section (a first-order filter has zero second coefficients)
        section = np.zeros((1, 6))
        section[0, : b.size], section[0, 3 : 3 + a.size] = b, a
        states = None
        if z is not None:
            states = np.zeros((1, 2, z.shape[1]))
            states[0, : a.size - 1] = z
        return _from_columns(_cascade(section, cols, states), shape, axis)
    return _from_columns(_recursion(b, a, cols, z), shape, axis)


def _state_shape(shape: tuple[int, ...], axis: int, p: int) -> tuple[int, ...]:
    out = list(shape)
    out[axis] = p
    return tuple(out)


def sosfilt(
    sos: np.ndarray, x: np.ndarray, axis: int = -1, zi: np.ndarray | None = None
) -> np.ndarray:
    """Cascade of second-order sections along `axis` (``scipy.signal.sosfilt``, without the
    final state). zi : (n_sections, ...) one state per section shaped like x with `axis` of
    length 2, or None."""
    if _signal is not None:
        x = np.asarray(x, dtype=np.float64)
        if zi is None:
            return np.asarray(_signal.sosfilt(sos, x, axis=axis))
        return np.asarray(_signal.sosfilt(sos, x, axis=axis, zi=zi)[0])
    sos = np.asarray(sos, dtype=np.float64)
    cols, shape = _as_columns(x, axis)
    states = None
    if zi is not None:
        states = np.stack(
            [
                _as_columns(np.broadcast_to(zi[s], _state_shape(x.shape, axis, 2)), axis)[0]
                for s in range(sos.shape[0])
            ]
        )
    return _from_columns(_cascade(sos, cols, states), shape, axis)


def _odd_extension(x: np.ndarray, n: int) -> np.ndarray:
    """x (along axis 0) extended by n samples at each end, point-symmetric about its ends
    (``scipy.signal``'s "odd" padding)."""
    if n < 1:
        return np.asfortranarray(x)
    ext = np.empty((x.shape[0] + 2 * n, *x.shape[1:]), order="F")  # as the recursion wants it
    ext[:n] = 2 * x[:1] - x[n:0:-1]
    ext[n:-n] = x
    ext[-n:] = 2 * x[-1:] - x[-2 : -(n + 2) : -1]
    return ext


def sosfiltfilt(
    sos: np.ndarray, x: np.ndarray, axis: int = -1, padlen: int | None = None
) -> np.ndarray:
    """Zero-phase forward-backward filtering by second-order sections
    (``scipy.signal.sosfiltfilt`` with its default odd padding of `padlen` samples, by
    default 3 (2 n_sections + 1)), initial states at the step-response steady state of the
    first sample of each pass."""
    sos = np.asarray(sos, dtype=np.float64)
    if _signal is not None:
        return np.asarray(_signal.sosfiltfilt(sos, x, axis=axis, padlen=padlen))
    ntaps = 2 * sos.shape[0] + 1
    ntaps -= min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    edge = 3 * ntaps if padlen is None else padlen
    if np.shape(x)[axis] <= edge:
        raise ValueError(
            f"The length of the input vector x must be greater than padlen, which is {edge}."
        )
    kernel = _sos_kernel()
    if kernel is not None:
        return _sosfiltfilt_rows(kernel, sos, x, axis, edge)
    cols, shape = _as_columns(x, axis)
    ext = _odd_extension(cols, edge)
    zi = sosfilt_zi(sos)[:, :, None]  # (n_sections, 2, 1): times each column's first value
    y = _cascade(sos, ext, zi * ext[:1])
    rev = np.asfortranarray(y[::-1])
    y = _cascade(sos, rev, zi * rev[:1])[::-1]
    if edge > 0:
        y = y[edge:-edge]
    return _from_columns(y, shape, axis)


def _sosfiltfilt_rows(
    kernel: Any, sos: np.ndarray, x: np.ndarray, axis: int, edge: int
) -> np.ndarray:
    """`sosfiltfilt` in scipy.signal's compiled loop, which filters C-ordered rows in place:
    the padded signal is built once as rows, filtered forward, copied reversed and filtered
    again, with no other copy (the same sums as the column path, in the same order)."""
    moved = np.moveaxis(np.asarray(x, dtype=np.float64), axis, -1)
    shape = moved.shape
    rows = moved.reshape(-1, shape[-1])
    n = rows.shape[1]
    ext = np.empty((rows.shape[0], n + 2 * edge))
    ext[:, edge : edge + n] = rows
    if edge > 0:  # scipy.signal's "odd" padding, as `_odd_extension`
        ext[:, :edge] = 2 * rows[:, :1] - rows[:, edge:0:-1]
        ext[:, -edge:] = 2 * rows[:, -1:] - rows[:, -2 : -(edge + 2) : -1]
    sos = np.ascontiguousarray(sos)
    zi = sosfilt_zi(sos)[None, :, :]  # (1, n_sections, 2): times each row's first value
    kernel(sos, ext, zi * ext[:, :1, None])
    rev = ext[:, ::-1].copy()
    kernel(sos, rev, zi * rev[:, :1, None])
    y = rev[:, ::-1][:, edge : edge + n].reshape(shape)
    return np.ascontiguousarray(np.moveaxis(y, -1, axis))


def padded_rows(n_rows: int, n: int, padlen: int, dtype: type = np.float64) -> np.ndarray:
    """An uninitialised C-ordered (n_rows, n + 2 padlen) buffer for `sosfiltfilt_padded`: the
    caller writes its n_rows signals of n samples into ``buf[:, padlen : padlen + n]``."""
    return np.empty((n_rows, n + 2 * padlen), dtype=dtype)


def sosfiltfilt_padded(sos: np.ndarray, buf: np.ndarray, padlen: int, step: int = 1) -> np.ndarray:
    """``sosfiltfilt(sos, x, axis=1, padlen=padlen)[:, ::step]`` of the rows x =
    ``buf[:, padlen:-padlen]`` of a `padded_rows` buffer, computed in that buffer (overwritten).

    The same sums in the same order as `sosfiltfilt` (scipy.signal's odd padding, steady-state
    initial states), without its copies: the padding is written around the signals in place,
    the forward pass runs in the buffer, the backward pass in one reversed copy, and only every
    `step`-th output sample is kept (a zero-phase low-pass that is its own anti-alias filter
    before decimation). Returns (n_rows, ceil(n / step)), a strided view of that copy.

    A complex buffer carries two real signals per row (real and imaginary part): the real
    filter acts on each part alone, bit for bit as on a real row (the imaginary parts of
    the coefficients are zero, and x + 0 = x), in one pass of the loop for both: two
    signals for a little more than the time of one.

    sos : (n_sections, 6) real; buf : (n_rows, n + 2 padlen) float64 or complex128,
    C-ordered, n > padlen.
    """
    sos = np.ascontiguousarray(sos, dtype=np.float64)
    n = buf.shape[1] - 2 * padlen
    if n <= padlen:
        raise ValueError(
            f"The length of the input vector x must be greater than padlen, which is {padlen}."
        )
    kernel = _sos_kernel()
    if _signal is not None or kernel is None:
        x = buf[:, padlen : padlen + n]
        if not np.iscomplexobj(x):
            return sosfiltfilt(sos, x, axis=1, padlen=padlen)[:, ::step]
        parts = sosfiltfilt(sos, np.concatenate((x.real, x.imag)), axis=1, padlen=padlen)
        out = np.empty((x.shape[0], parts[:, ::step].shape[1]), dtype=x.dtype)
        out.real, out.imag = parts[: x.shape[0], ::step], parts[x.shape[0] :, ::step]
        return out
    if padlen > 0:  # scipy.signal's "odd" padding, as `_odd_extension`
        first, last = buf[:, padlen : padlen + 1], buf[:, padlen + n - 1 : padlen + n]
        buf[:, :padlen] = 2 * first - buf[:, 2 * padlen : padlen : -1]
        buf[:, padlen + n :] = 2 * last - buf[:, padlen + n - 2 : n - 2 : -1]
    zi = sosfilt_zi(sos)[None, :, :]  # (1, n_sections, 2): times each row's first value
    sos = sos.astype(buf.dtype)  # the loop wants one dtype for all three
    kernel(sos, buf, zi * buf[:, :1, None])
    _reverse_rows(buf)
    kernel(sos, buf, zi * buf[:, :1, None])
    # output sample i (time order) sits at buf[:, padlen + n - 1 - i]
    return buf[:, padlen + n - 1 : padlen - 1 if padlen > 0 else None : -1][:, ::step]


def _reverse_rows(buf: np.ndarray, chunk: int = 1 << 13) -> None:
    """Reverse every row of the C-ordered 2-D `buf` in place, `chunk` samples from each end at
    a time (a reversed copy of a trip-long buffer is a fresh allocation as large, whose first
    touch costs more than the copy itself)."""
    width = buf.shape[1]
    half = width // 2
    for a in range(0, half, chunk):
        b = min(a + chunk, half)
        left, right = buf[:, a:b], buf[:, width - b : width - a]
        held = left.copy()
        left[:] = right[:, ::-1]
        right[:] = held[:, ::-1]


def _fast_length(n: int) -> int:
    """The smallest 2^a 3^b 5^c >= n (a fast FFT size)."""
    best = 1 << max(n - 1, 0).bit_length()
    f5 = 1
    while f5 < best:
        f35 = f5
        while f35 < best:
            f = f35
            while f < n:
                f *= 2
            best = min(best, f)
            f35 *= 3
        f5 *= 5
    return best


def correlate_full(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Full cross-correlation c[k] = sum_i x[i + k - (len(y) - 1)] y[i], k = 0 ..
    len(x) + len(y) - 2, by FFT (``scipy.signal.correlate(x, y, mode="full", method="fft")``
    for real 1-D inputs)."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    size = x.size + y.size - 1
    nfft = _fast_length(size)
    spec = np.fft.rfft(x, nfft) * np.fft.rfft(y[::-1], nfft)
    return np.fft.irfft(spec, nfft)[:size]


def moving_mean(x: np.ndarray, size: int, axis: int = 0, mode: str = "nearest") -> np.ndarray:
    """Mean over windows of `size` samples along `axis`, the window of sample i starting at
    i - size // 2 (``scipy.ndimage.uniform_filter1d``, origin 0). mode : "nearest" repeats the
    edge samples beyond the ends, "constant" counts zeros there."""
    x = np.moveaxis(np.asarray(x, dtype=np.float64), axis, 0)
    left = size // 2
    pad = [(left, size - 1 - left)] + [(0, 0)] * (x.ndim - 1)
    if mode == "nearest":
        padded = np.pad(x, pad, mode="edge")
    elif mode == "constant":
        padded = np.pad(x, pad, mode="constant")
    else:
        raise ValueError(f"mode must be 'nearest' or 'constant', got {mode!r}")
    # window sums by doubling: sums of 2^b samples from sums of 2^(b-1), and the window of
    # `size` samples as the sums of the powers of two its binary digits name (for 25: 16 + 8 +
    # 1), about log2(size) + popcount(size) passes over the array instead of size - 1
    n = x.shape[0]
    total: np.ndarray | None = None
    # the powers' sums alternate between the padded copy and one more buffer (no allocation
    # per pass: on this path a fresh array's first touch costs about as much as two passes)
    buffers = (padded, np.empty_like(padded) if size > 1 else padded)
    power, current, width, offset, remaining = padded, 0, 1, 0, size
    while True:
        if remaining & 1:
            part = power[offset : offset + n]
            total = part.copy() if total is None else np.add(total, part, out=total)
            offset += width
        remaining >>= 1
        if not remaining:
            break
        m = power.shape[0] - width
        current = 1 - current
        power = np.add(power[:m], power[width : width + m], out=buffers[current][:m])
        width *= 2
    assert total is not None
    total /= size
    return np.moveaxis(total, 0, axis)
