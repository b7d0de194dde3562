"""The numpy code that stands in for scipy on the estimate path (scipy.signal is a second of
imports, scipy.ndimage and scipy.spatial a fifth each) against scipy itself: the filters of
app.estimation.filters to ~1e-12 on signals like the estimator's (IMU at 200 Hz, speeds on
coarse grids, slow high-passes whose poles are close to the unit circle), the running median
of the trip parser and the close-pair search of the loop closures exactly."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from app.estimation import filters


@pytest.fixture(autouse=True, params=["kernel", "lapack"])
def _recursion_path(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Each test runs on both of the estimate path's recursions: scipy.signal's compiled
    second-order-section loop loaded on its own (`filters._sos_kernel`, the default) and the
    LAPACK solves (when that loop cannot be loaded), even if a test before them in this
    process called `filters.use_compiled_filters()`."""
    monkeypatch.setattr(filters, "_signal", None)
    if request.param == "lapack":
        monkeypatch.setattr(filters, "_kernel", False)
    else:
        assert filters._sos_kernel() is not None, "scipy's _sosfilt loop no longer loads"
    return str(request.param)


def _signal(n: int, cols: int = 0, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    shape = (n,) if cols == 0 else (n, cols)
    t = np.arange(n)[:, None] if cols else np.arange(n)
    return 9.8 + np.sin(t / 37.0) + 0.3 * rng.standard_normal(shape) + 1e-4 * t


def _close(
    ours: np.ndarray, ref: np.ndarray, rtol: float = 1e-12, of: np.ndarray | None = None
) -> None:
    """|ours - ref| <= rtol times the largest |ref| (or |of|, the input, when given: a
    high-pass's output is small beside the input whose rounding it carries)."""
    scale = max(float(np.max(np.abs(ref if of is None else of))), 1e-300)
    assert ours.shape == ref.shape
    assert float(np.max(np.abs(ours - ref))) <= rtol * scale


CASES = [
    (2, 0.04, "low"),
    (2, 0.3, "low"),
    (2, 0.99, "low"),
    (4, 0.1, "low"),
    (2, 0.002, "high"),
    (2, 0.2, "high"),
    (2, (0.015, 0.08), "band"),
    (1, (0.1, 0.3), "band"),
    (3, (0.05, 0.4), "band"),
]


@pytest.mark.parametrize(("order", "wn", "btype"), CASES)
def test_butter_is_scipys_filter(order: int, wn: float | tuple[float, float], btype: str) -> None:
    ours = filters.butter(order, wn, btype)
    ref = signal.butter(order, wn, btype=btype, output="sos")
    # the same transfer function (the sections may be factored differently)
    w = np.linspace(0.0, np.pi, 257)
    h_ours = signal.sosfreqz(ours, worN=w)[1]
    h_ref = signal.sosfreqz(ref, worN=w)[1]
    assert np.max(np.abs(h_ours - h_ref)) < 1e-12
    _close(filters.sosfilt_zi(ours).sum(axis=0)[:1], signal.sosfilt_zi(ref).sum(axis=0)[:1], 1e-9)


def test_butter_refuses_what_does_not_pair() -> None:
    with pytest.raises(ValueError):
        filters.butter(3, 0.2, "low")
    with pytest.raises(ValueError):
        filters.butter(2, 1.2, "low")


@pytest.mark.parametrize(("order", "wn", "btype"), CASES)
@pytest.mark.parametrize("padlen", [None, 0, 150])
def test_sosfiltfilt_matches_scipy(
    order: int, wn: float | tuple[float, float], btype: str, padlen: int | None
) -> None:
    sos = signal.butter(order, wn, btype=btype, output="sos")
    x = _signal(3000)
    ref = signal.sosfiltfilt(sos, x, padlen=padlen)
    _close(filters.sosfiltfilt(sos, x, padlen=padlen), ref, of=x)
    _close(filters.sosfiltfilt(filters.butter(order, wn, btype), x, padlen=padlen), ref, of=x)


def test_sosfiltfilt_along_an_axis_of_a_2d_array() -> None:
    sos = signal.butter(2, 0.04, output="sos")
    x = _signal(5000, cols=3, seed=1)
    _close(
        filters.sosfiltfilt(sos, x, axis=0, padlen=750),
        signal.sosfiltfilt(sos, x, axis=0, padlen=750),
    )
    _close(filters.sosfiltfilt(sos, x.T, axis=1), signal.sosfiltfilt(sos, x.T, axis=1))


@pytest.mark.parametrize("step", [1, 4])
@pytest.mark.parametrize(("n", "padlen"), [(3000, 150), (3001, 150), (40, 39), (500, 0)])
def test_sosfiltfilt_padded_is_sosfiltfilt_and_decimation(step: int, n: int, padlen: int) -> None:
    """The in-place zero-phase filter of the timeline (`filters.sosfiltfilt_padded`): real
    rows as scipy.signal.sosfiltfilt then every step-th sample; a complex row's real and
    imaginary parts each bit for bit as that real row."""
    sos = signal.butter(2, 0.04, output="sos")
    x = _signal(n, cols=4, seed=5).T.copy()  # (4, n)
    ref = signal.sosfiltfilt(sos, x, axis=1, padlen=padlen)[:, ::step]
    buf = filters.padded_rows(4, n, padlen)
    buf[:, padlen : padlen + n] = x
    real = filters.sosfiltfilt_padded(sos, buf, padlen, step)
    _close(real, ref)
    pairs = filters.padded_rows(2, n, padlen, np.complex128)
    pairs[:, padlen : padlen + n].real = x[:2]
    pairs[:, padlen : padlen + n].imag = x[2:]
    both = filters.sosfiltfilt_padded(sos, pairs, padlen, step)
    assert np.array_equal(both.real, real[:2]) and np.array_equal(both.imag, real[2:])
    with pytest.raises(ValueError):
        filters.sosfiltfilt_padded(sos, filters.padded_rows(1, 10, 10), 10)


def test_sosfiltfilt_refuses_a_signal_shorter_than_its_padding() -> None:
    sos = signal.butter(2, 0.1, output="sos")
    with pytest.raises(ValueError):
        filters.sosfiltfilt(sos, np.ones(9))


def test_sosfilt_with_and_without_initial_state() -> None:
    sos = signal.butter(2, (0.015, 0.08), btype="band", output="sos")
    x = _signal(2000, seed=2)
    _close(filters.sosfilt(sos, x), signal.sosfilt(sos, x))
    zi = signal.sosfilt_zi(sos) * x[0]
    _close(filters.sosfilt(sos, x, zi=zi), signal.sosfilt(sos, x, zi=zi)[0])


@pytest.mark.parametrize(("freq_hz", "damping", "rate_hz"), [(1.25, 0.5, 50.0), (0.9, 0.3, 200.0)])
def test_bilinear_lfilter_and_lfilter_zi(freq_hz: float, damping: float, rate_hz: float) -> None:
    w = 2 * np.pi * freq_hz
    num, den = [w * w], [1.0, 2 * damping * w, w * w]
    b, a = filters.bilinear(num, den, rate_hz)
    b_ref, a_ref = signal.bilinear(num, den, fs=rate_hz)
    _close(b, b_ref, 1e-14)
    _close(a, a_ref, 1e-14)
    zi, zi_ref = filters.lfilter_zi(b, a), signal.lfilter_zi(b_ref, a_ref)
    _close(zi, zi_ref, 1e-13)
    x = _signal(4000, seed=3) - 9.8
    _close(
        filters.lfilter(b, a, x, zi=zi * x[0]), signal.lfilter(b_ref, a_ref, x, zi=zi_ref * x[0])[0]
    )
    _close(filters.lfilter(b, a, x), signal.lfilter(b_ref, a_ref, x))
    rows = _signal(6 * 700, seed=4).reshape(6, 700)
    ref = signal.lfilter(b_ref, a_ref, rows, axis=1, zi=zi_ref[None, :] * rows[:, :1])[0]
    _close(filters.lfilter(b, a, rows, axis=1, zi=zi[None, :] * rows[:, :1]), ref)


@pytest.mark.parametrize("order", [1, 3])
def test_lfilter_of_other_orders(order: int) -> None:
    """Order 1 runs as one section with zero second coefficients, order 3 in LAPACK."""
    b, a = signal.butter(order, 0.05)
    x = _signal(3000, seed=5)
    zi = signal.lfilter_zi(b, a) * x[0]
    _close(filters.lfilter(b, a, x), signal.lfilter(b, a, x))
    _close(filters.lfilter(b, a, x, zi=zi), signal.lfilter(b, a, x, zi=zi)[0])


def test_lfilter_of_nothing_is_nothing() -> None:
    b, a = filters.bilinear([1.0], [1.0, 1.0, 1.0], 10.0)
    assert filters.lfilter(b, a, np.zeros(0)).size == 0


@pytest.mark.parametrize(("n", "m"), [(1000, 1000), (777, 777), (5, 9), (1201, 301)])
def test_correlate_full_matches_scipy(n: int, m: int) -> None:
    rng = np.random.default_rng(n)
    x, y = rng.standard_normal(n), rng.standard_normal(m)
    ref = signal.correlate(x, y, mode="full", method="fft")
    _close(filters.correlate_full(x, y), ref, 1e-12)
    assert int(np.argmax(filters.correlate_full(x, y))) == int(np.argmax(ref))


def test_fast_length_is_5_smooth_and_minimal() -> None:
    from scipy.fft import next_fast_len

    for n in (1, 2, 7, 97, 1000, 1999, 65537, 200001):
        assert filters._fast_length(n) == next_fast_len(n, real=True)


@pytest.mark.parametrize("size", [3, 4, 25, 60])
@pytest.mark.parametrize("mode", ["nearest", "constant"])
def test_moving_mean_is_ndimages_uniform_filter(size: int, mode: str) -> None:
    from scipy import ndimage

    x = _signal(2000, cols=3, seed=size)
    ref = ndimage.uniform_filter1d(x, size, axis=0, mode=mode)
    _close(filters.moving_mean(x, size, axis=0, mode=mode), ref)
    _close(filters.moving_mean(x[:, 0], size, mode=mode), ref[:, 0])
    _close(
        filters.moving_mean(x[:5, 0], size, mode=mode),
        ndimage.uniform_filter1d(x[:5, 0], size, mode=mode),
    )


@pytest.mark.parametrize("n", [3, 9, 10, 500])
def test_running_median_is_ndimages_median_filter(n: int) -> None:
    from scipy.ndimage import median_filter

    from app.trips.parse import running_median

    x = np.round(_signal(n, seed=n) * 100) / 100  # quantised, like a barometer: ties
    np.testing.assert_array_equal(running_median(x, 9), median_filter(x, size=9, mode="nearest"))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_close_pairs_are_the_kd_trees(seed: int) -> None:
    from scipy.spatial import cKDTree

    from app.estimation.offset import close_pairs

    rng = np.random.default_rng(seed)
    # a track that comes back over itself (the pairs a loop closure needs), and scattered points
    s = np.arange(0.0, 3000.0, 2.0)
    lap = np.column_stack([300 * np.cos(s / 300), 200 * np.sin(s / 150)])
    pts = np.vstack([lap + rng.normal(0, 3, lap.shape), rng.uniform(-400, 400, (500, 2))])
    for radius in (0.5, 8.0, 40.0):
        i, j = close_pairs(pts, radius)
        assert (i < j).all()
        ref = cKDTree(pts).query_pairs(radius, output_type="ndarray")
        assert i.size == ref.shape[0]
        ours = np.unique(i * pts.shape[0] + j)
        assert ours.size == i.size  # no pair twice
        np.testing.assert_array_equal(ours, np.sort(ref[:, 0] * pts.shape[0] + ref[:, 1]))
    assert close_pairs(pts[:1], 8.0)[0].size == 0


def test_the_compiled_path_gives_the_estimate_paths_results(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """`use_compiled_filters()` (workers, evaluate) hands the recursions to scipy.signal: the
    same outputs as either recursion of the estimate path to ~1e-12, with and without states,
    along either axis; the input is never written to."""
    x = _signal(5000, 3, seed=4)
    band = filters.butter(2, (0.015, 0.08), "band")
    high = filters.butter(2, 0.002, "high")
    b, a = filters.bilinear([40.0], [1.0, 5.0, 40.0], fs=200.0)
    zi = filters.lfilter_zi(b, a)

    def run() -> list[np.ndarray]:
        return [
            filters.sosfiltfilt(band, x, axis=0),
            filters.sosfiltfilt(high, x[:, 0]),
            filters.sosfiltfilt(band, x.T, axis=1, padlen=150),
            filters.sosfilt(band, x, axis=0),
            filters.sosfilt(band, x, axis=0, zi=filters.sosfilt_zi(band)[:, :, None] * x[:1]),
            filters.lfilter(b, a, x[:, 1]),
            filters.lfilter(b, a, x.T, axis=1, zi=zi[None, :] * x.T[:, :1]),
        ]

    before = x.copy()
    ours = run()
    np.testing.assert_array_equal(x, before)  # the in-place loop works on copies
    filters.use_compiled_filters()
    assert filters._signal is signal
    compiled = run()
    for mine, ref in zip(ours, compiled, strict=True):
        _close(mine, ref, of=x)
