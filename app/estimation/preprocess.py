"""Sec. 3.1.1: one uniform timeline, zero-phase low-pass filtering, speed on the timeline,
and the OBD-to-phone clock offset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.estimation import filters
from app.estimation.params import PreprocessParams
from app.estimation.robust import MAD_TO_SIGMA
from app.geodesy import TrackPlane
from app.trips.model import GpsSeries, SpeedSeries, Trip, Vector3Series


@dataclass
class Timeline:
    """IMU signals on a uniform timeline.

    Attributes
    ----------
    t_s : (n,) seconds on the trip clock, step 1 / rate_hz.
    acc : (n, 3) accelerometer, m/s^2, phone axes, low-passed.
    gyro : (n, 3) gyroscope, rad/s, phone axes, low-passed.
    valid : (n,) False inside gaps of the raw streams longer than `max_gap_s`.
    """

    t_s: np.ndarray
    rate_hz: float
    acc: np.ndarray
    gyro: np.ndarray
    valid: np.ndarray
    # the rate the parameters' sample counts are counted at (`PreprocessParams.rate_hz`); 0:
    # rate_hz
    count_rate_hz: float = 0.0

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    def samples(self, count: int) -> int:
        """A parameter's sample count (at `count_rate_hz`) at this timeline's rate, >= 1."""
        ratio = self.rate_hz / (self.count_rate_hz or self.rate_hz)
        return max(1, math.ceil(count * ratio - 1e-9))


def lowpass(
    x: np.ndarray, cutoff_hz: float, rate_hz: float, order: int = 2, axis: int = 0
) -> np.ndarray:
    """Zero-phase Butterworth low-pass (forward-backward, so the phase is exactly zero).

    Parameters
    ----------
    x : array, filtered along `axis`.
    cutoff_hz : -3 dB frequency of the designed filter (the forward-backward pass makes it -6 dB).
    """
    if x.shape[axis] < 16:
        return np.array(x, dtype=float)
    nyq = 0.5 * rate_hz
    wn = min(cutoff_hz / nyq, 0.99)
    sos = filters.butter(order, wn, "low")
    padlen = min(x.shape[axis] - 1, int(3 * rate_hz / max(cutoff_hz, 1e-3)))
    return filters.sosfiltfilt(sos, x, axis=axis, padlen=padlen)


def block_means(x: np.ndarray, factor: int) -> np.ndarray:
    """(n // factor, ...) means of consecutive blocks of `factor` samples of x (n, ...) along
    axis 0 (the last n % factor samples dropped).

    The blocks' samples are added in turn from strided slices: numpy's mean over a short axis
    (``reshape(-1, factor).mean(axis=1)``) is 3-10x slower, and gives the same sums for
    factor < 8 (its pairwise summation starts at 8).
    """
    n = x.shape[0] // factor * factor
    out = np.array(x[0:n:factor], dtype=np.float64)
    for j in range(1, factor):
        out += x[j:n:factor]
    out /= factor
    return out


def _coarse_rate_hz(cutoff_hz: float) -> float:
    """Rate of the coarse grid a slow low-pass runs on: 20x its cut-off (what a zero-phase
    2nd-order filter needs to be exact to well below a percent), at least 10 Hz."""
    return max(20.0 * cutoff_hz, 10.0)


def lowpass_slow(x: np.ndarray, cutoff_hz: float, rate_hz: float) -> np.ndarray:
    """`lowpass` for cut-offs far below the sample rate, computed at a reduced rate.

    The signal is block-averaged to about 20x the cut-off (the boxcar is the anti-alias
    filter), low-passed there and interpolated back at the block centres, so the result keeps
    zero phase; 10-100x cheaper than filtering every sample of an hour at 200 Hz.
    """
    factor = int(rate_hz // _coarse_rate_hz(cutoff_hz))
    if factor < 4 or x.shape[0] < 64 * factor:
        return lowpass(x, cutoff_hz, rate_hz)
    blocks = block_means(x, factor)
    low = lowpass(blocks, cutoff_hz, rate_hz / factor)
    centres = (np.arange(blocks.shape[0]) + 0.5) * factor - 0.5
    idx = np.arange(x.shape[0])
    if x.ndim == 1:
        return np.interp(idx, centres, low)
    return np.column_stack([np.interp(idx, centres, low[:, k]) for k in range(x.shape[1])])


def weighted_lowpass_slow(
    x: np.ndarray, weight: np.ndarray, cutoff_hz: float, rate_hz: float
) -> np.ndarray:
    """LP(weight * x) / LP(weight) (a normalised convolution) with `lowpass_slow`'s low-pass,
    the division done at the reduced rate (one interpolation back, not two).

    x, weight : (n,) samples and their weights (>= 0) at `rate_hz`. Where the weights around a
    sample are small the result is the weighted neighbours' value.
    """
    factor = int(rate_hz // _coarse_rate_hz(cutoff_hz))
    if factor < 4 or x.shape[0] < 64 * factor:
        num = lowpass(weight * x, cutoff_hz, rate_hz)
        return num / np.maximum(lowpass(weight, cutoff_hz, rate_hz), 1e-3)
    n = x.shape[0] // factor * factor
    w_blocks = block_means(weight, factor)
    wx_blocks = block_means(weight[:n] * x[:n], factor)
    coarse = rate_hz / factor
    low = lowpass(wx_blocks, cutoff_hz, coarse) / np.maximum(
        lowpass(w_blocks, cutoff_hz, coarse), 1e-3
    )
    centres = (np.arange(w_blocks.size) + 0.5) * factor - 0.5
    return np.interp(np.arange(x.shape[0]), centres, low)


def _resample_vector(series: Vector3Series, t: np.ndarray) -> np.ndarray:
    out = np.empty((t.size, 3))
    for k in range(3):
        out[:, k] = np.interp(t, series.t_s, series.xyz[:, k])
    return out


def _gap_mask(src_t: np.ndarray, t: np.ndarray, max_gap_s: float) -> np.ndarray:
    """True where the sample of `t` (increasing, s) lies within a raw-stream interval of
    `src_t` no longer than max_gap_s (the samples strictly inside a longer one are False)."""
    gaps = np.flatnonzero(np.diff(src_t) > max_gap_s)
    ok = np.ones(t.size, dtype=bool)
    lo = np.searchsorted(t, src_t[gaps], side="right")
    hi = np.searchsorted(t, src_t[gaps + 1], side="left")
    for a, b in zip(lo.tolist(), hi.tolist(), strict=True):
        ok[a:b] = False
    return ok


def _interp_pairs(t: np.ndarray, acc: Vector3Series, gyro: Vector3Series, out: np.ndarray) -> None:
    """The accelerometer's and the gyroscope's axes linearly interpolated at `t` (n,) s into
    the three complex rows of `out` (3, n) as real + 1j imaginary part: acc x + 1j acc y,
    gyro x + 1j gyro y, acc z + 1j gyro z.

    Two signals on the same time stamps are interpolated as one complex signal (`np.interp`
    searches the time stamps once for both; the same values to an ulp): each stream's x and
    y, and the two z axes when both streams share their time stamps (as a phone's usually
    do); else each z on its own.
    """
    for row, (stream, i) in enumerate(((acc, 0), (gyro, 0))):
        both = np.empty(stream.t_s.size, dtype=np.complex128)
        both.real, both.imag = stream.xyz[:, i], stream.xyz[:, i + 1]
        out[row] = np.interp(t, stream.t_s, both)
    if acc.t_s is gyro.t_s or np.array_equal(acc.t_s, gyro.t_s):
        both = np.empty(acc.t_s.size, dtype=np.complex128)
        both.real, both.imag = acc.xyz[:, 2], gyro.xyz[:, 2]
        out[2] = np.interp(t, acc.t_s, both)
    else:
        out[2].real = np.interp(t, acc.t_s, acc.xyz[:, 2])
        out[2].imag = np.interp(t, gyro.t_s, gyro.xyz[:, 2])


def build_timeline(trip: Trip, params: PreprocessParams) -> Timeline:
    """Resample accelerometer and gyroscope onto one uniform timeline and low-pass them.

    Both streams are interpolated at `rate_hz` into one padded (3, n) complex buffer (rows:
    acc x + 1j acc y, gyro x + 1j gyro y, acc z + 1j gyro z; `_interp_pairs`) and low-passed
    there together, zero phase (`lowpass`'s design and padding; one pass of the compiled loop
    filters a row's real and imaginary parts apart, as two real rows, bit for bit:
    `filters.sosfiltfilt_padded`); of the result only every `decimation`-th sample is kept:
    the low-pass is the anti-alias filter.
    """
    acc, gyro = trip.accelerometer, trip.gyroscope
    t0 = max(acc.t_s[0], gyro.t_s[0])
    t1 = min(acc.t_s[-1], gyro.t_s[-1])
    rate_hz = params.rate_hz
    dt = 1.0 / rate_hz
    t = t0 + np.arange(int(np.floor((t1 - t0) / dt)) + 1) * dt
    step = params.decimation
    n = t.size
    if n < 16:  # too short to filter (as `lowpass`)
        a, g = _resample_vector(acc, t)[::step], _resample_vector(gyro, t)[::step]
    else:
        cutoff_hz = params.lowpass_cutoff_hz
        padlen = min(n - 1, int(3 * rate_hz / max(cutoff_hz, 1e-3)))
        buf = filters.padded_rows(3, n, padlen, np.complex128)
        _interp_pairs(t, acc, gyro, buf[:, padlen : padlen + n])
        sos = filters.butter(2, min(cutoff_hz / (0.5 * rate_hz), 0.99), "low")
        low = filters.sosfiltfilt_padded(sos, buf, padlen, step)  # (3, ceil(n / step))
        a = np.stack((low[0].real, low[0].imag, low[2].real), axis=1)
        g = np.stack((low[1].real, low[1].imag, low[2].imag), axis=1)
    # the zero-phase low-pass is the anti-alias filter: nothing above ~4 Hz is left to fold
    t = t[::step]
    valid = _gap_mask(acc.t_s, t, params.max_gap_s)
    if gyro.t_s is not acc.t_s and not np.array_equal(gyro.t_s, acc.t_s):
        valid &= _gap_mask(gyro.t_s, t, params.max_gap_s)
    return Timeline(
        t.copy(),
        rate_hz / step,
        np.ascontiguousarray(a),
        np.ascontiguousarray(g),
        valid,
        rate_hz,
    )


def gps_speed(gps: GpsSeries, params: PreprocessParams) -> tuple[np.ndarray, np.ndarray]:
    """GNSS speed per fix: Doppler speed where reported, else from positions.

    Returns the fix times (k,) s and speeds (k,) m/s, outliers replaced (`hampel`) and clipped
    to [0, `max_gnss_speed_mps`].
    """
    v = gps.speed_mps.copy()
    missing = ~np.isfinite(v)
    if missing.any():
        x, y = TrackPlane.around(gps.lon_deg, gps.lat_deg).to_xy(gps.lon_deg, gps.lat_deg)
        step = np.hypot(np.diff(x), np.diff(y))
        dt = np.maximum(np.diff(gps.t_s), 1e-3)
        v_pos = np.concatenate(([0.0], step / dt))
        k = params.position_speed_fixes
        v_pos = np.convolve(v_pos, np.ones(k) / k, mode="same")
        v[missing] = v_pos[missing]
    v = hampel(
        v, params.hampel_half_window_fixes, params.hampel_n_sigma, params.hampel_min_deviation_mps
    )
    return gps.t_s, np.clip(v, 0.0, params.max_gnss_speed_mps)


def hampel(
    x: np.ndarray, half_window: int = 3, n_sigma: float = 3.0, min_deviation: float = 0.05
) -> np.ndarray:
    """Replace samples further than n_sigma robust deviations (at least `min_deviation`) from
    their running median over 2 half_window + 1 samples (a multipath speed outlier) by it."""
    if x.size < 2 * half_window + 1:
        return x
    pad = np.pad(x, half_window, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(pad, 2 * half_window + 1)
    med = np.median(windows, axis=1)
    mad = MAD_TO_SIGMA * np.median(np.abs(windows - med[:, None]), axis=1)
    bad = np.abs(x - med) > n_sigma * np.maximum(mad, min_deviation)
    out = x.copy()
    out[bad] = med[bad]
    return out


def speed_on_timeline(
    t_src: np.ndarray, v_src: np.ndarray, t: np.ndarray, cutoff_hz: float, rate_hz: float
) -> np.ndarray:
    """Interpolate a speed stream onto the timeline and smooth it (zero phase).

    The smoothing runs on a grid of ~20x the cut-off (a speed sampled at 1-10 Hz holds nothing
    faster), then the result is interpolated onto the timeline.
    """
    grid_hz = _coarse_rate_hz(cutoff_hz)
    if t.size < 64 or grid_hz >= rate_hz:
        v = np.interp(t, t_src, v_src, left=v_src[0], right=v_src[-1])
        return np.clip(lowpass(v, cutoff_hz, rate_hz), 0.0, None)
    grid = np.arange(t[0], t[-1] + 0.5 / grid_hz, 1.0 / grid_hz)
    v = np.interp(grid, t_src, v_src, left=v_src[0], right=v_src[-1])
    smooth = lowpass(v, cutoff_hz, grid_hz)
    return np.clip(np.interp(t, grid, smooth), 0.0, None)


# up to this many lags the correlation is summed lag by lag (one dot product each, O(n) per
# lag); beyond, the whole cross-correlation by FFT
_DIRECT_MAX_LAGS = 256


def _xcorr_lag(a: np.ndarray, b: np.ndarray, max_lag: int) -> tuple[int, float]:
    """Lag (in samples) that best aligns b to a: a[i] ~ b[i + lag], |lag| <= max_lag.

    a, b : (n,) the two signals (standardised here). The correlation at a lag is
    sum_i a[i] b[i + lag] / n over the overlap, computed only at the 2 max_lag + 1 lags
    searched (by FFT when there are more than `_DIRECT_MAX_LAGS`). Returns (lag, corr).
    """
    a = (a - a.mean()) / (a.std() + 1e-12)
    b = (b - b.mean()) / (b.std() + 1e-12)
    n = a.size
    max_lag = max(min(max_lag, n - 1), 0)
    lags = np.arange(-max_lag, max_lag + 1)
    if lags.size > _DIRECT_MAX_LAGS:
        corr = filters.correlate_full(b, a)[lags + n - 1] / n
    else:
        corr = np.array([float(np.dot(b[lag:], a[: n - lag])) for lag in lags[lags >= 0]])
        back = [float(np.dot(b[: n + lag], a[-lag:])) for lag in lags[lags < 0]]
        corr = np.concatenate((back, corr)) / n
    i = int(np.argmax(corr))
    return int(lags[i]), float(corr[i])


def estimate_obd_offset_from_gps(
    obd: SpeedSeries, gps_t_s: np.ndarray, gps_speed_mps: np.ndarray, params: PreprocessParams
) -> tuple[float, float]:
    """Clock offset (s) to ADD to OBD time stamps so OBD speed lines up with GNSS speed.

    Cross-correlates the two speeds' derivatives at `obd_clock_rate_hz` (derivatives give a
    sharp peak; speeds themselves a broad one) within +-`max_obd_clock_offset_s`. GNSS Doppler
    speed (`gps_speed`, (k,) m/s at `gps_t_s`) is time-stamped on the phone clock.
    Returns (offset_s, peak correlation); (0, 0) when the streams overlap too little.
    """
    t_g, v_g = gps_t_s, gps_speed_mps
    max_offset_s = params.max_obd_clock_offset_s
    lo = max(obd.t_s[0], t_g[0])
    hi = min(obd.t_s[-1], t_g[-1])
    if hi - lo < params.obd_clock_min_overlap_s:
        return 0.0, 0.0
    rate = params.obd_clock_rate_hz
    t = np.arange(lo - max_offset_s, hi + max_offset_s, 1.0 / rate)
    vg = np.interp(t, t_g, v_g)
    vo = np.interp(t, obd.t_s, obd.speed_mps)
    ag = np.gradient(lowpass(vg, params.obd_clock_lowpass_hz, rate), 1.0 / rate)
    ao = np.gradient(lowpass(vo, params.obd_clock_lowpass_hz, rate), 1.0 / rate)
    lag, corr = _xcorr_lag(ag, ao, int(max_offset_s * rate))
    # ao[i + lag] ~ ag[i]: OBD events appear `lag` samples later -> subtract that time
    return -lag / rate, corr


def refine_offset_with_accelerometer(
    t: np.ndarray,
    forward_acc: np.ndarray,
    obd_t: np.ndarray,
    obd_v: np.ndarray,
    coarse_s: float,
    rate_hz: float,
    params: PreprocessParams,
) -> tuple[float, float]:
    """Refine the OBD clock offset by cross-correlating OBD-derived acceleration with the
    accelerometer's forward component (both high-passed at `obd_clock_highpass_hz` to drop the
    grade's contribution), within +-`obd_clock_refine_s` of `coarse_s`.

    Parameters
    ----------
    t : (n,) timeline, s; forward_acc : (n,) specific force along y_u, m/s^2.
    obd_t, obd_v : OBD-II time stamps (s, OBD clock) and speeds (m/s).
    coarse_s : the coarse offset (s) to refine.

    Returns (offset_s, peak correlation).
    """
    speed_cutoff_hz = params.speed_lowpass_cutoff_hz
    dec = max(int(rate_hz // params.obd_clock_refine_rate_hz), 1)
    tt = t[::dec]
    r = rate_hz / dec
    fwd = forward_acc[::dec]
    v = np.interp(tt, obd_t + coarse_s, obd_v)
    # OBD speed and forward force low-passed as two rows of one call, OBD speed
    # differentiated, then both high-passed together (rows are filtered independently)
    low = lowpass(np.stack((v, np.asarray(fwd, dtype=np.float64))), speed_cutoff_hz, r, axis=1)
    low[0] = np.gradient(low[0], 1.0 / r)
    sos = filters.butter(2, params.obd_clock_highpass_hz / (0.5 * r), "high")
    a_obd, f = filters.sosfiltfilt(sos, low, axis=1)
    lag, corr = _xcorr_lag(f, a_obd, int(params.obd_clock_refine_s * r))
    return coarse_s - lag / r, corr
