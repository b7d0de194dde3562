"""The timeline decimated after its low-pass (`preprocess.estimation_rate_hz`, 50 Hz): the
profile bins a faster car steps over are bridged, the parameters' sample counts keep their
meaning, a rate that does not divide is refused by name, and a trip's profile is the 200 Hz
one to a few thousandths of a degree."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from app.estimation.config import load_params
from app.estimation.grid import bin_means_bridged
from app.estimation.params import EstimationParams
from app.estimation.pipeline import estimate_trip
from app.estimation.preprocess import Timeline
from app.simulation import generate
from app.trips import parse_trip


def test_bins_that_consecutive_samples_step_over_are_interpolated() -> None:
    pos = np.array([0.2, 2.7, 5.2, 7.7])  # 2.5 bins per sample
    value = pos.copy()  # the value is the position: the bridge must give each bin's centre
    (mean,) = bin_means_bridged(pos, np.ones(4, bool), 9, value)
    want = [0.2, 1.5, 2.7, 3.5, 4.5, 5.2, 6.5, 7.7, np.nan]  # samples keep their own value
    assert np.allclose(mean, want, equal_nan=True)
    # driven the other way: the same bins
    (back,) = bin_means_bridged(pos[::-1], np.ones(4, bool), 9, value[::-1])
    assert np.allclose(back, want, equal_nan=True)


def test_an_unusable_sample_is_not_bridged_over() -> None:
    pos = np.array([0.2, 2.7, 5.2, 7.7])
    ok = np.array([True, False, True, True])
    mean, t = bin_means_bridged(pos, ok, 9, pos.copy(), 10.0 * pos)
    assert np.isnan(mean[1:5]).all()  # no pair of usable neighbours spans bins 1-4
    assert np.allclose(mean[[0, 5, 6, 7]], [0.2, 5.2, 6.5, 7.7])
    assert np.allclose(t[[0, 5, 6, 7]], [2.0, 52.0, 65.0, 77.0])


def test_sample_counts_are_counted_at_the_resample_rate() -> None:
    n = 10
    tl = Timeline(np.arange(n) / 50.0, 50.0, np.zeros((n, 3)), np.zeros((n, 3)), np.ones(n, bool))
    assert tl.samples(400) == 400  # no count rate: the timeline's own
    tl = replace(tl, count_rate_hz=200.0)
    assert (tl.samples(400), tl.samples(5), tl.samples(1)) == (100, 2, 1)


@pytest.mark.parametrize(
    ("rate", "message"),
    [("60", "must divide preprocess.rate_hz"), ("10", "at least 5x"), ("400", "must divide")],
)
def test_a_rate_that_does_not_divide_is_refused_by_name(rate: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        load_params(None, [f"preprocess.estimation_rate_hz={rate}"])


def test_the_profile_at_50_hz_is_the_200_hz_one() -> None:
    sim = generate("small", 7)
    base = EstimationParams()
    assert base.preprocess.decimation == 4
    at_200 = replace(base, preprocess=replace(base.preprocess, estimation_rate_hz=200.0))
    for st in sim.trips[:2]:
        out = {}
        for label, params in (("50", base), ("200", at_200)):
            res = estimate_trip(parse_trip(st.doc), None, None, params, keep_signals=True)
            assert res.status == "processed" and res.track is not None and res.signals is not None
            assert res.signals.t_s.size == pytest.approx(
                (res.signals.t_s[-1] - res.signals.t_s[0]) * float(label), rel=0.01
            )
            out[label] = res.track
        fast, slow = out["200"], out["50"]
        assert np.isfinite(slow.grade_deg).mean() > 0.99  # no bin left empty at speed
        diff = np.abs(np.interp(fast.distance_m, slow.distance_m, slow.grade_deg) - fast.grade_deg)
        diff = diff[np.isfinite(diff)]
        assert np.percentile(diff, 90) < 0.02, np.percentile(diff, 90)
