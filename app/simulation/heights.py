"""Error models of the phone's own height sources: the barometer and the GNSS altitude.

The terms and their sizes come from two real car drives with pressure and GNSS altitude side
by side (`sensorlogger-1hz-baro-philly`, see docs/simulator.md, "Height sources");
`fit_height_errors` measures the same terms on a drive, and tests/test_simulation_heights.py
checks that what it measures on the real drives lies inside the ranges drawn here.

Barometric height (m) = true height + weather trend (linear, m/h) + slow wander (OU)
+ cabin suction kappa * v^2 + HVAC/window steps, seen through a first-order lag, sampled at
the phone's rate with white noise, converted to hPa with the standard atmosphere and a base
(sea-level) pressure of the day. Sign convention: kappa > 0 means the barometer reads *higher*
at speed (the cabin's static pressure drops: suction), which is what the real drive shows.

GNSS altitude (m) = true height + geoid undulation (ellipsoid minus MSL, a constant of the
world) + Gauss-Markov error (sigma 1-4 m, tau 25-70 s) + white noise + rare multipath
outliers + a larger error near the overpass; the phone reports a 1-sigma vertical accuracy
that follows the true sigma within about +-30 %.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from scipy import signal

from app.simulation.sensors import _ou, _ou_fast
from app.simulation.vehicle import Kinematics

STANDARD_PRESSURE_HPA = 1013.25
# International standard atmosphere, troposphere: p = p0 (1 - 2.25577e-5 h)^5.25588
# (ICAO Doc 7488; h in metres above the level where the pressure is p0)
_ISA_K_PER_M = 2.25577e-5
_ISA_EXP = 5.25588
# Geoid undulation (WGS84 ellipsoid minus MSL) of the simulated worlds: EGM96 near Buffalo NY
# is about -35 m; phones report the ellipsoidal height (Android Location.getAltitude)
GEOID_UNDULATION_M = -34.0


def pressure_from_height_hpa(
    height_m: np.ndarray, base_pressure_hpa: float = STANDARD_PRESSURE_HPA
) -> np.ndarray:
    """Standard-atmosphere pressure (hPa) at `height_m` (m above the base level), shape kept."""
    return base_pressure_hpa * (1.0 - _ISA_K_PER_M * np.asarray(height_m, float)) ** _ISA_EXP


def height_from_pressure_m(
    pressure_hpa: np.ndarray, base_pressure_hpa: float = STANDARD_PRESSURE_HPA
) -> np.ndarray:
    """Standard-atmosphere height (m above the base level) of `pressure_hpa`, shape kept."""
    ratio = np.asarray(pressure_hpa, float) / base_pressure_hpa
    return (1.0 - ratio ** (1.0 / _ISA_EXP)) / _ISA_K_PER_M


@dataclass(frozen=True)
class BarometerModel:
    """Ranges of the barometer's error terms; each phone and trip draws its own values.

    Every pair is a uniform (low, high) range; heights are metres of barometric height.
    """

    base_pressure_hpa: tuple[float, float] = (990.0, 1030.0)  # sea-level pressure of the day
    weather_m_per_h: tuple[float, float] = (-7.0, 7.0)  # height-equivalent pressure trend
    wander_sigma_m: tuple[float, float] = (0.1, 0.4)  # slow random wander (OU)
    wander_tau_s: tuple[float, float] = (120.0, 600.0)
    suction_m_per_mps2: tuple[float, float] = (-0.004, 0.009)  # kappa, per phone and car
    steps_per_h: float = 0.5  # HVAC / window pressure steps (Poisson)
    step_m: tuple[float, float] = (0.3, 1.5)  # |step|, random sign
    step_rise_s: float = 2.0
    noise_m: tuple[float, float] = (0.03, 0.16)  # white noise of a 1 Hz sample
    lag_s: tuple[float, float] = (0.5, 2.0)  # first-order lag of the sensor's filter
    android_rate_hz: tuple[float, float] = (5.0, 25.0)
    ios_rate_hz: float = 1.0
    ios_fraction: float = 0.25  # share of phones that report at iOS's 1 Hz


@dataclass
class BarometerPhone:
    """What one phone's barometer is: drawn once per phone."""

    rate_hz: float
    noise_m: float  # white noise of a 1 Hz sample (per-sample std is noise_m * sqrt(rate_hz))
    lag_s: float
    suction_m_per_mps2: float


def draw_barometer_phone(model: BarometerModel, rng: np.random.Generator) -> BarometerPhone:
    """One phone's barometer from the model's ranges."""
    ios = bool(rng.uniform() < model.ios_fraction)
    rate = model.ios_rate_hz if ios else float(np.round(rng.uniform(*model.android_rate_hz)))
    return BarometerPhone(
        rate_hz=rate,
        noise_m=float(rng.uniform(*model.noise_m)),
        lag_s=float(rng.uniform(*model.lag_s)),
        suction_m_per_mps2=float(rng.uniform(*model.suction_m_per_mps2)),
    )


@dataclass
class BarometerStream:
    """A simulated barometer stream and the truth of its error terms.

    `t_s` (n,) on the kinematics' clock, `pressure_hpa` (n,); `truth` holds the drawn terms
    (JSON-ready, for `meta["barometer"]`), `height_error_m` (n,) the barometric height minus
    the true height at each sample (with the noise, before the conversion to pressure).
    """

    t_s: np.ndarray
    pressure_hpa: np.ndarray
    height_error_m: np.ndarray
    truth: dict[str, Any] = field(default_factory=dict)


def _first_order_lag(x: np.ndarray, lag_s: float, rate_hz: float) -> np.ndarray:
    """y' = (x - y) / lag, started at rest on x[0] (bilinear discretisation)."""
    b, a = signal.bilinear([1.0], [lag_s, 1.0], fs=rate_hz)
    zi = signal.lfilter_zi(b, a) * x[0]
    y, _ = signal.lfilter(b, a, x, zi=zi)
    return np.asarray(y)


def barometer(
    kin: Kinematics,
    model: BarometerModel,
    phone: BarometerPhone,
    rng: np.random.Generator,
    sim_rate_hz: float,
) -> BarometerStream:
    """Sample the phone's barometer over the kinematics `kin` (uses t_s, z_m, v_mps).

    Returns pressures in hPa at the phone's rate; `kin.z_m` is taken as height above mean sea
    level, converted with the standard atmosphere at a base pressure drawn for the day.
    """
    t_sim = kin.t_s
    t_rel = t_sim - t_sim[0]
    duration = float(t_rel[-1])
    base = float(rng.uniform(*model.base_pressure_hpa))
    weather = float(rng.uniform(*model.weather_m_per_h))
    wander_sigma = float(rng.uniform(*model.wander_sigma_m))
    wander_tau = float(rng.uniform(*model.wander_tau_s))
    n_steps = int(rng.poisson(model.steps_per_h * duration / 3600.0))
    step_t = np.sort(rng.uniform(0.0, duration, n_steps))
    step_h = rng.uniform(*model.step_m, n_steps) * rng.choice([-1.0, 1.0], n_steps)
    err = weather * t_rel / 3600.0
    err = err + _ou_fast(rng, t_rel, wander_sigma, wander_tau, coarse_dt=1.0)
    err = err + phone.suction_m_per_mps2 * kin.v_mps**2
    for ts, hs in zip(step_t, step_h, strict=True):
        err = err + hs * np.clip((t_rel - ts) / model.step_rise_s, 0.0, 1.0)
    seen = _first_order_lag(kin.z_m + err, phone.lag_s, sim_rate_hz)
    period = 1.0 / phone.rate_hz
    t = np.arange(t_sim[0] + rng.uniform(0.0, period), t_sim[-1], period)
    t = np.sort(t + rng.normal(0.0, 0.002 * period, t.size))
    t = t[(t >= t_sim[0]) & (t <= t_sim[-1])]
    h_seen = np.interp(t, t_sim, seen)
    h = h_seen + rng.normal(0.0, phone.noise_m * np.sqrt(phone.rate_hz), t.size)
    truth = {
        "rate_hz": phone.rate_hz,
        "noise_m": phone.noise_m,
        "lag_s": phone.lag_s,
        "suction_m_per_mps2": phone.suction_m_per_mps2,
        "base_pressure_hpa": base,
        "weather_m_per_h": weather,
        "wander_sigma_m": wander_sigma,
        "wander_tau_s": wander_tau,
        "steps": [
            {"t_s": float(a), "height_m": float(b)} for a, b in zip(step_t, step_h, strict=True)
        ],
    }
    return BarometerStream(
        t, pressure_from_height_hpa(h, base), h - np.interp(t, t_sim, kin.z_m), truth
    )


@dataclass(frozen=True)
class GnssAltitudeModel:
    """Ranges of the GNSS altitude error (metres), drawn per trip."""

    sigma_m: tuple[float, float] = (1.0, 4.0)  # Gauss-Markov error std
    tau_s: tuple[float, float] = (25.0, 70.0)
    white_m: float = 0.3
    outlier_fraction: float = 0.01  # multipath
    outlier_m: tuple[float, float] = (5.0, 20.0)
    near_structure_m: float = 60.0  # within this of the overpass...
    near_structure_sigma_m: float = 6.0  # ...this much more white error (multipath, masking)
    geoid_undulation_m: float = GEOID_UNDULATION_M
    # reported vertical accuracy = true 1-sigma x a factor drawn in `accuracy_ratio` per trip
    # (the real drives: 1.04 and 0.69), wandering slowly (OU, 10 % over `accuracy_tau_s`)
    accuracy_ratio: tuple[float, float] = (0.65, 1.3)
    accuracy_clip: tuple[float, float] = (0.55, 1.5)
    accuracy_tau_s: float = 300.0


@dataclass
class GnssAltitude:
    """GNSS altitude (m, ellipsoidal) at the fixes and the phone's reported 1-sigma (m)."""

    altitude_m: np.ndarray
    vertical_accuracy_m: np.ndarray
    error_m: np.ndarray  # altitude minus true MSL height minus the geoid undulation
    truth: dict[str, Any] = field(default_factory=dict)


def gnss_altitude(
    kin: Kinematics,
    fix_t_s: np.ndarray,
    latency_s: float,
    model: GnssAltitudeModel,
    rng: np.random.Generator,
    structure_xy_m: np.ndarray | None = None,
) -> GnssAltitude:
    """GNSS altitude at the fix times `fix_t_s` (n,), of the position `latency_s` earlier."""
    t = np.asarray(fix_t_s, float)
    t_true = t - latency_s
    sigma = float(rng.uniform(*model.sigma_m))
    tau = float(rng.uniform(*model.tau_s))
    n = t.size
    err = _ou(rng, t, sigma, tau) + rng.normal(0.0, model.white_m, n)
    sigma_t = np.full(n, float(np.hypot(sigma, model.white_m)))
    if structure_xy_m is not None:
        x = np.interp(t_true, kin.t_s, kin.xy_m[:, 0])
        y = np.interp(t_true, kin.t_s, kin.xy_m[:, 1])
        near = np.hypot(x - structure_xy_m[0], y - structure_xy_m[1]) < model.near_structure_m
        err[near] += rng.normal(0.0, model.near_structure_sigma_m, int(near.sum()))
        sigma_t[near] = np.hypot(sigma_t[near], model.near_structure_sigma_m)
    outlier = rng.uniform(size=n) < model.outlier_fraction
    n_out = int(outlier.sum())
    err[outlier] += rng.uniform(*model.outlier_m, n_out) * rng.choice([-1.0, 1.0], n_out)
    ratio0 = float(rng.uniform(*model.accuracy_ratio))
    ratio = ratio0 * np.exp(_ou(rng, t, 0.1, model.accuracy_tau_s)) if n else np.ones(0)
    ratio = np.clip(ratio, *model.accuracy_clip)
    alt = np.interp(t_true, kin.t_s, kin.z_m) + model.geoid_undulation_m + err
    truth = {
        "sigma_m": sigma,
        "tau_s": tau,
        "white_m": model.white_m,
        "geoid_undulation_m": model.geoid_undulation_m,
        "accuracy_ratio": ratio0,
        "outliers": n_out,
    }
    return GnssAltitude(alt, sigma_t * ratio, err, truth)


@dataclass
class HeightErrorFit:
    """The height error terms measured on one drive (see `fit_height_errors`).

    weather_m_per_h : drift of the barometric height against the GNSS altitude (m/h; > 0: the
        barometer reads higher as time goes on, the pressure of the day falling).
    suction_m_per_mps2 : kappa, barometric minus GNSS height per (m/s)^2 of speed.
    offset_m : GNSS altitude minus standard-atmosphere barometric height at the start (m).
    gnss_minus_baro_sigma_m : std of the remaining GNSS-minus-barometer residual (m).
    gnss_tau_s : its correlation time (s), from an exponential fit to its autocorrelation.
    outlier_fraction : share of samples rejected as outliers (beyond 4 robust sigma).
    baro_noise_m : white noise of a 1 Hz barometric height (m), from the quietest 30 s windows.
    relative_altitude_diff_m : std of the phone's relativeAltitude minus the height from its
        pressure (m), when given.
    vertical_accuracy_ratio : median reported vertical accuracy / the residual sigma.
    n_samples : samples with all of pressure, GNSS altitude and speed.
    """

    weather_m_per_h: float
    suction_m_per_mps2: float
    offset_m: float
    gnss_minus_baro_sigma_m: float
    gnss_tau_s: float
    outlier_fraction: float
    baro_noise_m: float
    relative_altitude_diff_m: float | None
    vertical_accuracy_ratio: float | None
    n_samples: int

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _autocorrelation_tau_s(t_s: np.ndarray, r: np.ndarray, max_lag_s: int = 240) -> float:
    """Correlation time (s) of residuals `r` sampled at whole seconds `t_s` (gaps allowed).

    The autocorrelation over the pairs present at each lag is fitted by A exp(-lag / tau) on
    the lags where it exceeds 0.2 (A < 1 absorbs a white part).
    """
    k = np.round(t_s - t_s[0]).astype(int)
    grid = np.full(int(k[-1]) + 1, np.nan)
    grid[k] = r - np.mean(r)
    var = float(np.nanmean(grid**2))
    lags, acs = [], []
    for lag in range(1, min(max_lag_s, grid.size // 3)):
        prod = grid[:-lag] * grid[lag:]
        ok = np.isfinite(prod)
        if ok.sum() < 20:
            continue
        ac = float(np.mean(prod[ok])) / var
        if ac < 0.2:
            break
        lags.append(lag)
        acs.append(ac)
    if len(lags) < 2:
        return float(lags[0]) if lags else 1.0
    slope, _ = np.polyfit(np.asarray(lags, float), np.log(acs), 1)
    return float(-1.0 / slope) if slope < 0 else float("inf")


def _baro_noise_m(t_s: np.ndarray, height_m: np.ndarray, window_s: float = 30.0) -> float:
    """White noise (m) of 1 Hz heights: 10th percentile over windows of std(diff2) / sqrt(6).

    The second difference of white noise has std sigma * sqrt(6); that of the true height is
    small only where the car rests or drives at constant grade, hence the quietest windows.
    """
    d2 = np.diff(height_m, 2) / np.sqrt(6.0)
    # only triples of consecutive seconds
    dt = np.diff(t_s)
    ok = (np.abs(dt[:-1] - 1.0) < 0.01) & (np.abs(dt[1:] - 1.0) < 0.01) & np.isfinite(d2)
    tw = t_s[1:-1][ok]
    d2 = d2[ok]
    if d2.size < 10:
        return float("nan")
    win = np.floor((tw - tw[0]) / window_s).astype(int)
    counts = np.bincount(win)
    stds = [float(np.std(d2[win == w])) for w in np.unique(win) if counts[w] >= 20]
    if not stds:
        return float(np.std(d2))
    # the 10th percentile of m-sample stds of pure noise sits 1.28 standard errors
    # (sigma / sqrt(2 (m - 1))) below sigma: undo that so pure noise is measured unbiased
    m = float(np.median(counts[counts >= 20]))
    return float(np.percentile(stds, 10) / (1.0 - 1.2816 / np.sqrt(2.0 * (m - 1.0))))


def fit_height_errors(
    t_s: np.ndarray,
    pressure_hpa: np.ndarray,
    gnss_alt_m: np.ndarray,
    speed_mps: np.ndarray,
    *,
    relative_altitude_m: np.ndarray | None = None,
    vertical_accuracy_m: np.ndarray | None = None,
) -> HeightErrorFit:
    """Measure the barometer's and GNSS altitude's error terms on one drive.

    Parameters
    ----------
    t_s : (n,) seconds, 1 Hz (gaps allowed); all arrays on this grid, NaN where missing.
    pressure_hpa : (n,) barometer, hPa. gnss_alt_m : (n,) GNSS altitude, m.
    speed_mps : (n,) speed, m/s (GNSS Doppler is fine).
    relative_altitude_m : (n,) the phone's own barometric height (iOS/Sensor Logger), optional.
    vertical_accuracy_m : (n,) the reported 1-sigma vertical accuracy, optional.

    GNSS minus barometric height is fitted by least squares as offset + slope * t + c * v^2,
    with samples beyond 4 robust sigma (median absolute deviation) rejected and refitted
    three times; weather = -slope, kappa = -c (barometer-height convention).
    """
    t = np.asarray(t_s, float)
    h_baro = height_from_pressure_m(pressure_hpa)
    ok_baro = np.isfinite(h_baro)
    noise = _baro_noise_m(t[ok_baro], h_baro[ok_baro])
    d = np.asarray(gnss_alt_m, float) - h_baro
    v = np.asarray(speed_mps, float)
    ok = np.isfinite(d) & np.isfinite(v)
    tt, dd, vv = t[ok], d[ok], v[ok]
    design = np.column_stack([np.ones(tt.size), (tt - t[0]) / 3600.0, vv**2])
    inl = np.ones(tt.size, dtype=bool)
    coef = np.zeros(3)
    for _ in range(4):
        coef, *_ = np.linalg.lstsq(design[inl], dd[inl], rcond=None)
        res = dd - design @ coef
        mad = 1.4826 * float(np.median(np.abs(res[inl] - np.median(res[inl]))))
        inl = np.abs(res) <= 4.0 * max(mad, 1e-6)
    res = dd - design @ coef
    sigma = float(np.std(res[inl]))
    tau = _autocorrelation_tau_s(tt[inl], res[inl])
    rel = None
    if relative_altitude_m is not None:
        e = np.asarray(relative_altitude_m, float) - h_baro
        e = e[np.isfinite(e)]
        rel = float(np.std(e)) if e.size else None
    ratio = None
    if vertical_accuracy_m is not None:
        va = np.asarray(vertical_accuracy_m, float)[ok]
        va = va[np.isfinite(va)]
        ratio = float(np.median(va) / sigma) if va.size else None
    return HeightErrorFit(
        weather_m_per_h=float(-coef[1]),
        suction_m_per_mps2=float(-coef[2]),
        offset_m=float(coef[0]),
        gnss_minus_baro_sigma_m=sigma,
        gnss_tau_s=tau,
        outlier_fraction=float(1.0 - inl.mean()),
        baro_noise_m=noise,
        relative_altitude_diff_m=rel,
        vertical_accuracy_ratio=ratio,
        n_samples=int(ok.sum()),
    )


def to_1hz(
    t_s: np.ndarray, values: np.ndarray, grid_t_s: np.ndarray, max_gap_s: float = 1.5
) -> np.ndarray:
    """Mean of `values` over each second centred on `grid_t_s` (NaN where none lie within).

    Bins a faster stream (a 5-25 Hz barometer) onto a 1 Hz grid as a 1 Hz logger would; a
    stream at or below 1 Hz gives its nearest sample (interpolating would average its noise
    away), NaN where none lies within `max_gap_s` / 2.
    """
    t = np.asarray(t_s, float)
    x = np.asarray(values, float)
    g = np.asarray(grid_t_s, float)
    if t.size > 1 and np.median(np.diff(t)) < 0.75:
        idx = np.floor(t - g[0] + 0.5).astype(int)
        keep = (idx >= 0) & (idx < g.size)
        sums = np.bincount(idx[keep], x[keep], minlength=g.size)
        cnt = np.bincount(idx[keep], minlength=g.size)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(cnt > 0, sums / np.maximum(cnt, 1), np.nan)
    j = np.clip(np.searchsorted(t, g), 1, t.size - 1)
    nearest = np.where(np.abs(t[j] - g) < np.abs(t[j - 1] - g), j, j - 1)
    out = x[nearest].astype(float)
    out[np.abs(t[nearest] - g) > 0.5 * max_gap_s] = np.nan
    return out
