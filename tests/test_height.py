"""The joint level fit over the trip's height sources (app.estimation.height) and the supported
span of a trip's profile (app.estimation.track.supported_span)."""

from __future__ import annotations

import numpy as np
import pytest

from app.estimation.height import fit_level, pressure_to_height_m
from app.estimation.params import EndsParams, HeightParams
from app.estimation.track import supported_span
from app.trips.model import BarometerSeries, GpsSeries

STEP_M = 2.0


def ou(rng: np.random.Generator, t_s: np.ndarray, sigma: float, tau_s: float) -> np.ndarray:
    out = np.zeros(t_s.size)
    out[0] = rng.normal(0.0, sigma)
    for i in range(1, t_s.size):
        rho = np.exp(-(t_s[i] - t_s[i - 1]) / tau_s)
        out[i] = rho * out[i - 1] + sigma * np.sqrt(1 - rho * rho) * rng.normal()
    return out


class Drive:
    """A 4 km drive at 8-16 m/s over hills, its gyro profile off by `offset_deg`."""

    def __init__(self, seed: int, offset_deg: float = 1.5, length_m: float = 4000.0) -> None:
        rng = np.random.default_rng(seed)
        self.rng = rng
        self.x_m = (np.arange(int(length_m / STEP_M)) + 0.5) * STEP_M
        self.true_deg = 3.0 * np.sin(2 * np.pi * self.x_m / 900.0) + 1.0 * np.sin(
            2 * np.pi * self.x_m / 310.0
        )
        self.height_m = np.cumsum(np.sin(np.radians(self.true_deg))) * STEP_M
        self.offset_deg = offset_deg
        self.grade_deg = self.true_deg + offset_deg + rng.normal(0.0, 0.2, self.x_m.size)
        self.t_s = np.arange(0.0, 400.0, 0.1) + 1.0e9
        speed = 12.0 + 4.0 * np.sin(2 * np.pi * np.arange(self.t_s.size) / 1500.0)
        odo = np.concatenate(([0.0], np.cumsum(speed[1:] * 0.1)))
        keep = odo < length_m - 5
        self.t_s, self.speed_mps, self.odometer_m = self.t_s[keep], speed[keep], odo[keep]

    def true_height_at(self, t_s: np.ndarray) -> np.ndarray:
        return np.interp(np.interp(t_s, self.t_s, self.odometer_m), self.x_m, self.height_m)

    def gps(self, sigma_m: float = 2.5, outliers: int = 0) -> GpsSeries:
        t = np.arange(self.t_s[0], self.t_s[-1], 1.0)
        alt = self.true_height_at(t) + 120.0 + ou(self.rng, t, sigma_m, 35.0)
        alt[self.rng.choice(t.size, outliers, replace=False)] += 40.0
        n = np.full(t.size, np.nan)
        return GpsSeries(t, n, n, n, n, n, alt, np.full(t.size, sigma_m))

    def barometer(self, weather_m_per_h: float = 5.0, cabin: float = 0.006) -> BarometerSeries:
        t = np.arange(self.t_s[0], self.t_s[-1], 0.2)
        v = np.interp(t, self.t_s, self.speed_mps)
        h = (
            self.true_height_at(t)
            + 30.0
            + weather_m_per_h * (t - t[0]) / 3600.0
            - cabin * v * v
            + self.rng.normal(0.0, 0.05, t.size)
        )
        p = 1013.25 * (1.0 - h / 44330.8) ** (1.0 / 0.190263)
        return BarometerSeries(t, p)

    def fit(self, **kw):  # type: ignore[no-untyped-def]
        return fit_level(
            self.x_m,
            self.grade_deg,
            STEP_M,
            self.t_s,
            self.odometer_m,
            self.speed_mps,
            HeightParams(),
            **kw,
        )


def test_pressure_to_height_is_the_standard_atmosphere() -> None:
    assert pressure_to_height_m(np.array([1013.25]))[0] == pytest.approx(0.0, abs=1e-9)
    # 1 hPa is about 8.3 m near sea level
    assert np.diff(pressure_to_height_m(np.array([1013.25, 1012.25])))[0] == pytest.approx(
        8.3, abs=0.1
    )


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_gnss_altitude_alone_recovers_the_offset(seed: int) -> None:
    d = Drive(seed)
    fit = d.fit(gps=d.gps())
    assert fit is not None
    assert fit.offset_deg == pytest.approx(d.offset_deg, abs=max(3 * fit.offset_se_deg, 0.05))
    assert fit.offset_se_deg < 0.2
    assert fit.carried_by.startswith("gnss")


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_barometer_carries_the_level_with_weather_and_cabin_suction(seed: int) -> None:
    d = Drive(seed)
    fit = d.fit(barometer=d.barometer(weather_m_per_h=-6.0, cabin=0.007))
    assert fit is not None
    # with no absolute source the weather trend and the offset share the priors: still close
    assert abs(fit.offset_deg - d.offset_deg) < 0.1
    both = d.fit(barometer=d.barometer(), gps=d.gps())
    assert both is not None
    assert abs(both.offset_deg - d.offset_deg) < 0.08
    assert both.sources["barometer"].share > both.sources["gnss"].share
    assert both.offset_se_deg < 0.1 and fit.offset_se_deg < 0.1


def test_gnss_outliers_do_not_drag_the_level() -> None:
    d = Drive(4)
    clean = d.fit(gps=d.gps())
    d = Drive(4)
    dirty = d.fit(gps=d.gps(outliers=25))
    assert clean is not None and dirty is not None
    assert abs(dirty.offset_deg - d.offset_deg) < 0.15
    assert dirty.sources["gnss"].outliers >= 20


def test_no_height_source_gives_no_fit_and_the_dem_alone_is_left_to_the_paper_fit() -> None:
    d = Drive(5)
    assert d.fit() is None
    elev = d.height_m + 50.0
    assert d.fit(dem_elevation_m=elev, dem_weight=np.ones(elev.size)) is None


def test_the_fit_reports_its_drift_knots_and_sources() -> None:
    d = Drive(6)
    fit = d.fit(gps=d.gps(), barometer=d.barometer())
    assert fit is not None
    assert fit.drift_x_m[0] == 0.0 and fit.drift_x_m[-1] >= d.x_m[-1]
    assert np.all(np.abs(fit.drift_deg) < 0.5)
    shares = sum(r.share for r in fit.sources.values())
    assert shares == pytest.approx(1.0, abs=1e-6)
    rep = fit.sources["barometer"].as_dict()
    assert set(rep) >= {"share", "n", "residual_m", "outliers", "terms"}


def test_supported_span_leaves_out_handling_and_creeping_ends() -> None:
    rate_hz = 50.0
    n = int(120 * rate_hz)
    t = np.arange(n) / rate_hz
    speed = np.clip(t - 5.0, 0.0, 12.0)  # creeps away after 5 s
    speed[t > 110] = np.clip(120.0 - t[t > 110], 0.0, None)
    rates = np.random.default_rng(0).normal(0.0, np.radians(1.0), (n, 2))
    # the phone is put into its holder at 3-4 s: 60 deg in a second
    rates[(t > 3) & (t < 4), 0] += np.radians(60.0)
    # a pothole at 50 s: a sharp jolt that swings back
    rates[(t > 50) & (t < 50.1), 1] += np.radians(150.0)
    rates[(t > 50.1) & (t < 50.2), 1] -= np.radians(150.0)
    i0, i1, events = supported_span(speed, rates, rate_hz, EndsParams())
    assert events == 1
    assert t[i0] >= 6.0  # after the handling and its margin, once the car moves at 2 m/s
    assert t[i1 - 1] == pytest.approx(118.0, abs=0.1)


def test_a_phone_handled_all_along_supports_nothing() -> None:
    rate_hz = 50.0
    n = int(60 * rate_hz)
    rates = np.zeros((n, 2))
    rates[::100, 0] = np.radians(20.0) * rate_hz  # 20 deg turned every 2 s
    i0, i1, events = supported_span(np.full(n, 10.0), rates, rate_hz, EndsParams())
    assert events > 10
    assert (i1 - i0) / rate_hz < 10.0


def test_a_pass_level_is_applied_after_a_slip_and_not_for_barometer_noise() -> None:
    from app.estimation.height import slip_shrunk_level_deg

    p = HeightParams()
    # a few hundredths of a degree: the barometer's own error over a pass, the offset kept
    assert abs(slip_shrunk_level_deg(0.06, 0.02, p)) < 0.005
    assert abs(slip_shrunk_level_deg(-0.12, 0.02, p)) < 0.02
    # a degree: the phone slipped in its holder, the pass takes the barometer's level
    assert slip_shrunk_level_deg(1.0, 0.02, p) == pytest.approx(1.0, abs=0.02)
    assert slip_shrunk_level_deg(-0.8, 0.02, p) == pytest.approx(-0.8, abs=0.03)
    # no slip prior: the barometer's level as it is
    no_slip = HeightParams(pass_slip_prior=0.0)
    assert slip_shrunk_level_deg(0.06, 0.02, no_slip) == 0.06


def test_a_pass_level_from_a_fast_barometer_does_not_rest_on_its_end_samples() -> None:
    """A 25 Hz barometer with centimetres of white noise under a one-minute pass: the pass's
    level must not move with a few milliseconds of jitter in the profile's time grid (the
    Gauss-Markov whitening of samples 40 ms apart trusts their differences to millimetres, so
    unbinned the fit is the first sample against the last). Binned (the default) the spread
    over eight jitters is below 0.01 deg; unbinned (`pass_barometer_bin_s` = 0) it was 0.07 deg
    here, and tenths of a degree on simulated passes with a stop."""
    from app.estimation.height import pass_level_deg

    rng = np.random.default_rng(3)
    step_m, speed_mps = 0.2, 10.0
    x = np.arange(3000) * step_m  # 600 m
    true_deg = 2.0 + 1.5 * np.sin(2 * np.pi * x / 400.0)
    t0 = 1.0e9
    t_bins = t0 + x / speed_mps
    height = np.cumsum(np.sin(np.radians(true_deg))) * step_m
    tb = np.arange(t0, t_bins[-1], 0.04)
    hb = np.interp(tb, t_bins, height) + 7.0 + rng.normal(0.0, 0.04, tb.size)
    params = HeightParams()
    deltas = []
    for _ in range(8):
        jitter = rng.normal(0.0, 0.003, t_bins.size)
        fit = pass_level_deg(true_deg, t_bins + jitter, step_m, tb, hb, params)
        assert fit is not None
        deltas.append(fit[0])
    assert float(np.ptp(deltas)) < 0.02 and abs(float(np.mean(deltas))) < 0.05, deltas
