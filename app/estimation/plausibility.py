"""Is a trace what a phone in a moving car records? Detectors for fabricated or broken traces.

A crowd-sourcing service takes uploads from anyone with a token, so the per-trip stage must not
trust that a trace is real. Three detectors, each a pure function of arrays:

- `flat_fraction`: the share of a stream's time in which every axis is *exactly* constant. A live
  MEMS accelerometer or gyroscope always shows white noise of a few hundredths of its unit per
  sample (the noise density of phone-grade parts times the square root of the bandwidth), far
  above its quantisation step, so a stream that repeats the same reading for seconds was
  generated, replayed from a constant or frozen.
- `kinematic_violations`: seconds of a GNSS track during which the vehicle would have to be
  faster, accelerate or change its acceleration faster than a road vehicle can.
- `signal_fingerprint` / `replay_similarity`: a compact signal of the accelerometer's vibration
  envelope, compared by normalised cross-correlation over all time lags. Two drives, even of the
  same road by the same car, shake the phone differently from second to second; a replay of a
  recording (with shifted time stamps, cropped, resampled or with a little noise added) matches
  its original almost perfectly at one lag.

Numpy only; the orchestration (`app.processing.plausibility`) applies the thresholds and finds
the stored fingerprints to compare with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.geodesy import TrackPlane

# Fingerprint quantisation: z-scores clipped to +-4 and stored as int8 steps of 1/31.
_FP_CLIP = 4.0
_FP_SCALE = 31.0


@dataclass(frozen=True)
class PlausibilityParams:
    """Thresholds of the detectors (defaults are far outside what a real trip shows).

    Attributes
    ----------
    flat_window_s : window over which a stream counts as flat when no axis changes in it.
    flat_tolerance : largest peak-to-peak change (stream units) of a "constant" axis.
    max_flat_fraction : a trip whose accelerometer or gyroscope is flat for more than this
        share of its windows is rejected.
    max_speed_mps : fastest plausible road vehicle (70 m/s = 252 km/h).
    max_accel_mps2 : largest plausible longitudinal acceleration or braking (1.5 g; tyres on
        asphalt give about 1 g).
    max_jerk_mps3 : largest plausible rate of change of the acceleration, on a 1 s grid.
    max_violation_s : a trip is rejected when it violates a kinematic limit for longer than
        max(max_violation_s, max_violation_fraction * duration) (GNSS glitches last seconds).
    max_violation_fraction : see `max_violation_s`.
    fingerprint_rate_hz : bins per second of the fingerprint.
    replay_min_similarity : correlation above which a trip is a replay of a stored one.
    replay_min_overlap_s : shortest overlap of two fingerprints that is compared.
    """

    flat_window_s: float = 5.0
    flat_tolerance: float = 1e-6
    max_flat_fraction: float = 0.5
    max_speed_mps: float = 70.0
    max_accel_mps2: float = 15.0
    max_jerk_mps3: float = 40.0
    max_violation_s: float = 10.0
    max_violation_fraction: float = 0.02
    fingerprint_rate_hz: float = 4.0
    replay_min_similarity: float = 0.6
    replay_min_overlap_s: float = 120.0


# --- flat-lined sensors ----------------------------------------------------------------------


def flat_fraction(
    t_s: np.ndarray, values: np.ndarray, *, window_s: float = 5.0, tolerance: float = 1e-6
) -> float:
    """Share of the windows of a stream in which every column is constant.

    Parameters
    ----------
    t_s : (n,) increasing sample times, seconds.
    values : (n,) or (n, k) readings.
    window_s : window length, seconds; windows with fewer than 3 samples are not counted.
    tolerance : a column is constant in a window when its peak-to-peak range is <= tolerance.

    Returns
    -------
    fraction in [0, 1]; 0.0 for a stream too short to hold one window.
    """
    t = np.asarray(t_s, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 1:
        v = v[:, None]
    if t.size < 3:
        return 0.0
    window = np.floor((t - t[0]) / window_s).astype(np.int64)
    starts = np.flatnonzero(np.concatenate(([True], np.diff(window) > 0)))
    counts = np.diff(np.concatenate((starts, [t.size])))
    peak_to_peak = np.maximum.reduceat(v, starts, axis=0) - np.minimum.reduceat(v, starts, axis=0)
    flat = np.all(peak_to_peak <= tolerance, axis=1)
    counted = counts >= 3
    if not counted.any():
        return 0.0
    return float(flat[counted].mean())


# --- kinematics ------------------------------------------------------------------------------


@dataclass(frozen=True)
class KinematicViolations:
    """Seconds of a track beyond each limit, on a 1 s grid.

    speed_s : above the speed limit (from positions over >= 2 s baselines, or reported speed).
    accel_s : |acceleration| above its limit.
    jerk_s : |jerk| above its limit.
    duration_s : the track's duration.
    max_speed_mps : the fastest plausible-or-not speed seen (for the reason text).
    """

    speed_s: float
    accel_s: float
    jerk_s: float
    duration_s: float
    max_speed_mps: float


def track_speed_mps(
    t_s: np.ndarray, lat_deg: np.ndarray, lon_deg: np.ndarray, *, baseline_s: float = 2.0
) -> tuple[np.ndarray, np.ndarray]:
    """Speed from positions over baselines of at least `baseline_s` (GNSS noise of a few metres
    between 1 Hz fixes would otherwise fake speeds of several m/s).

    Returns (t_mid_s, speed_mps) at the middle of each baseline; empty for < 2 fixes.
    """
    t = np.asarray(t_s, dtype=np.float64)
    ok = np.isfinite(t) & np.isfinite(lat_deg) & np.isfinite(lon_deg)
    t, lat, lon = t[ok], np.asarray(lat_deg)[ok], np.asarray(lon_deg)[ok]
    if t.size < 2:
        return np.empty(0), np.empty(0)
    x, y = TrackPlane.around(lon, lat).to_xy(lon, lat)
    j = np.searchsorted(t, t + baseline_s, side="left")
    valid = j < t.size
    i = np.flatnonzero(valid)
    j = j[valid]
    if i.size == 0:
        return np.empty(0), np.empty(0)
    dt = t[j] - t[i]
    dist = np.hypot(x[j] - x[i], y[j] - y[i])
    return 0.5 * (t[i] + t[j]), dist / dt


def kinematic_violations(
    t_s: np.ndarray,
    lat_deg: np.ndarray,
    lon_deg: np.ndarray,
    speed_mps: np.ndarray | None = None,
    *,
    max_speed_mps: float = 70.0,
    max_accel_mps2: float = 15.0,
    max_jerk_mps3: float = 40.0,
) -> KinematicViolations:
    """How long a GNSS track breaks what a road vehicle can do.

    Speed comes from the positions (over 2 s baselines); the reported speed column counts too
    where it is finite. Acceleration and jerk are the first and second forward differences of
    the speed on a 1 s grid (the reported speed where at least half of it is finite, else the
    speed from positions).

    Parameters
    ----------
    t_s, lat_deg, lon_deg : (n,) fixes, seconds and WGS84 degrees.
    speed_mps : (n,) reported speed, NaN where missing; None when the track has none.
    """
    t = np.asarray(t_s, dtype=np.float64)
    if t.size < 2:
        return KinematicViolations(0.0, 0.0, 0.0, 0.0, 0.0)
    duration = float(t[-1] - t[0])
    grid = np.arange(np.floor(t[0]), np.ceil(t[-1]) + 1.0, 1.0)
    tm, v_pos = track_speed_mps(t, lat_deg, lon_deg)
    too_fast = np.zeros(grid.size, dtype=bool)
    top = 0.0
    if tm.size:
        # a grid second is too fast when a baseline around it is (no interpolation across gaps)
        k = np.clip(np.searchsorted(grid, tm), 0, grid.size - 1)
        np.logical_or.at(too_fast, k, v_pos > max_speed_mps)
        top = float(np.max(v_pos))
    v_rep = None
    if speed_mps is not None:
        v_rep = np.asarray(speed_mps, dtype=np.float64)
        fin = np.isfinite(v_rep)
        if fin.any():
            k = np.clip(np.searchsorted(grid, t[fin]), 0, grid.size - 1)
            np.logical_or.at(too_fast, k, v_rep[fin] > max_speed_mps)
            top = max(top, float(np.max(v_rep[fin])))
        if fin.mean() < 0.5:
            v_rep = None
    if v_rep is not None:
        fin = np.isfinite(v_rep)
        v_grid = np.interp(grid, t[fin], v_rep[fin])
    elif tm.size >= 2:
        v_grid = np.interp(grid, tm, v_pos)
    else:
        v_grid = np.zeros(grid.size)
    # one-sided differences: a central difference would not see a speed that zig-zags
    accel = np.diff(v_grid)
    jerk = np.diff(accel)
    return KinematicViolations(
        speed_s=float(too_fast.sum()),
        accel_s=float((np.abs(accel) > max_accel_mps2).sum()),
        jerk_s=float((np.abs(jerk) > max_jerk_mps3).sum()),
        duration_s=duration,
        max_speed_mps=top,
    )


# --- replay fingerprints ---------------------------------------------------------------------


def signal_fingerprint(
    t_s: np.ndarray,
    xyz: np.ndarray,
    *,
    rate_hz: float = 4.0,
    detrend_s: float = 4.0,
    phase: float = 0.0,
) -> np.ndarray:
    """The vibration envelope of an accelerometer stream, as int8 z-scores at `rate_hz`.

    Per bin of 1/rate_hz seconds (counted from the stream's first sample, so shifting every time
    stamp changes nothing): the log standard deviation of the acceleration magnitude (invariant
    to how the phone is oriented), minus its moving mean over `detrend_s`. The short detrending
    window removes what two drives of one road share (slower when turning, quiet at the same red
    light) and keeps the second-by-second shaking, which no two drives share.

    Parameters
    ----------
    t_s : (n,) increasing sample times, seconds.
    xyz : (n, 3) accelerometer readings, m/s^2.
    phase : offset of the bin grid, in bins (0 <= phase < 1); a cropped copy of a recording
        lines up with its original at one of a few phases (`phase_fingerprints`).

    Returns
    -------
    (m,) int8, m = duration * rate_hz; empty when the stream is shorter than two bins.
    """
    t = np.asarray(t_s, dtype=np.float64)
    if t.size < 4:
        return np.zeros(0, dtype=np.int8)
    a = np.linalg.norm(np.asarray(xyz, dtype=np.float64), axis=1)
    b = np.floor((t - t[0]) * rate_hz + phase).astype(np.int64)
    m = int(b[-1]) + 1
    cnt = np.bincount(b, minlength=m).astype(np.float64)
    has = cnt >= 2
    if m < 2 or has.sum() < 2:
        return np.zeros(0, dtype=np.int8)
    s1 = np.bincount(b, weights=a, minlength=m)
    s2 = np.bincount(b, weights=a * a, minlength=m)
    var = np.zeros(m)
    var[has] = np.maximum(s2[has] / cnt[has] - (s1[has] / cnt[has]) ** 2, 0.0)
    idx = np.arange(m)
    # the floor keeps a perfectly still (or flat-lined) stream from giving -inf
    feat = np.interp(idx, idx[has], 0.5 * np.log(var[has] + 1e-8))
    w = max(round(detrend_s * rate_hz), 1)
    pad = np.pad(feat, (w // 2, w - 1 - w // 2), mode="edge")
    feat = feat - np.convolve(pad, np.ones(w) / w, mode="valid")
    sd = float(feat.std())
    if sd <= 0:
        return np.zeros(m, dtype=np.int8)
    z = np.clip((feat - feat.mean()) / sd, -_FP_CLIP, _FP_CLIP)
    return np.round(z * _FP_SCALE).astype(np.int8)


def phase_fingerprints(
    t_s: np.ndarray, xyz: np.ndarray, *, rate_hz: float = 4.0, n_phases: int = 4
) -> list[np.ndarray]:
    """`signal_fingerprint` on `n_phases` bin grids offset by 1/n_phases of a bin each; the
    first (phase 0) is the one to store."""
    return [
        signal_fingerprint(t_s, xyz, rate_hz=rate_hz, phase=k / n_phases) for k in range(n_phases)
    ]


def _window_sums(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c1 = np.concatenate(([0.0], np.cumsum(x)))
    c2 = np.concatenate(([0.0], np.cumsum(x * x)))
    return c1[hi] - c1[lo], c2[hi] - c2[lo]


@dataclass(frozen=True)
class ReplayMatch:
    """Best alignment of two fingerprints.

    similarity : Pearson correlation at the best lag (-1..1; 0 when nothing overlaps enough).
    lag_s : b's time shift relative to a at that lag (b[i] lines up with a[i + lag]).
    overlap_s : length of the compared overlap.
    """

    similarity: float
    lag_s: float
    overlap_s: float


def replay_similarity(
    a: np.ndarray, b: np.ndarray, *, rate_hz: float = 4.0, min_overlap_s: float = 120.0
) -> ReplayMatch:
    """Largest normalised cross-correlation of two fingerprints over all lags with at least
    `min_overlap_s` of overlap (FFT for the products, cumulative sums for the window moments).
    """
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    n, m = x.size, y.size
    min_n = max(int(np.ceil(min_overlap_s * rate_hz)), 2)
    if n < min_n or m < min_n:
        return ReplayMatch(0.0, 0.0, 0.0)
    size = 1 << int(np.ceil(np.log2(n + m)))
    # cross[k] = sum_i x[i + lag] * y[i] for lag = k - (m - 1)
    cross = np.fft.irfft(np.fft.rfft(x, size) * np.conj(np.fft.rfft(y, size)), size)
    lags = np.arange(-(m - 1), n)
    prod = np.concatenate((cross[size - (m - 1) :], cross[:n])) if m > 1 else cross[:n]
    # overlap of x[lag : lag + m] with y: x indices [max(lag, 0), min(lag + m, n))
    xlo = np.maximum(lags, 0)
    xhi = np.minimum(lags + m, n)
    ylo = xlo - lags
    yhi = xhi - lags
    count = xhi - xlo
    keep = count >= min_n
    if not keep.any():
        return ReplayMatch(0.0, 0.0, 0.0)
    sx, sxx = _window_sums(x, xlo[keep], xhi[keep])
    sy, syy = _window_sums(y, ylo[keep], yhi[keep])
    n_k = count[keep].astype(np.float64)
    cov = prod[keep] - sx * sy / n_k
    den = np.sqrt(np.maximum(sxx - sx * sx / n_k, 0.0) * np.maximum(syy - sy * sy / n_k, 0.0))
    r = np.where(den > 0, cov / np.where(den > 0, den, 1.0), 0.0)
    k = int(np.argmax(r))
    return ReplayMatch(float(r[k]), float(lags[keep][k]) / rate_hz, float(n_k[k]) / rate_hz)


def best_replay_match(
    stored: np.ndarray,
    variants: list[np.ndarray],
    *,
    rate_hz: float = 4.0,
    min_overlap_s: float = 120.0,
) -> ReplayMatch:
    """The best `replay_similarity` of a stored fingerprint with any phase variant of a new
    trip's (`phase_fingerprints`)."""
    best = ReplayMatch(0.0, 0.0, 0.0)
    for v in variants:
        match = replay_similarity(stored, v, rate_hz=rate_hz, min_overlap_s=min_overlap_s)
        if match.similarity > best.similarity:
            best = match
    return best


def encode_fingerprint(fp: np.ndarray) -> bytes:
    """int8 fingerprint -> bytes (one byte per bin)."""
    return np.asarray(fp, dtype=np.int8).tobytes()


def decode_fingerprint(blob: bytes) -> np.ndarray:
    return np.frombuffer(blob, dtype=np.int8).copy()
