"""Truth discovery: CRH recovers the truth and down-weights a noisy source; the known traps."""

from __future__ import annotations

import numpy as np
import pytest

from app.aggregation import discover_truth


def claims(n_good: int, n_bad: int, n_obj: int = 2000, bad_sigma: float = 1.5, seed: int = 0):
    rng = np.random.default_rng(seed)
    truth = rng.normal(0.0, 2.0, n_obj)
    sig = np.r_[np.full(n_good, 0.2), np.full(n_bad, bad_sigma)]
    c = truth + rng.normal(0.0, 1.0, (n_good + n_bad, n_obj)) * sig[:, None]
    c[rng.uniform(size=c.shape) < 0.3] = np.nan
    return truth, c


@pytest.mark.parametrize("method", ["crh", "gtm", "catd"])
def test_weighted_methods_beat_the_mean_with_a_noisy_source(method: str) -> None:
    truth, c = claims(8, 2)
    res = discover_truth(c, method)
    mean = discover_truth(c, "mean")
    rmse = np.sqrt(np.nanmean((res.truth - truth) ** 2))
    rmse_mean = np.sqrt(np.nanmean((mean.truth - truth) ** 2))
    assert rmse < 0.8 * rmse_mean
    assert res.weights[8:].max() < 0.7 * res.weights[:8].min()


def test_crh_recovers_the_truth_of_consistent_sources() -> None:
    truth, c = claims(10, 0)
    res = discover_truth(c, "crh")
    assert np.sqrt(np.nanmean((res.truth - truth) ** 2)) < 0.1


def test_two_sources_fall_back_to_the_mean() -> None:
    _, c = claims(1, 1)
    res = discover_truth(c, "crh")
    assert res.method == "mean"
    ok = np.isfinite(c).all(axis=0)
    assert np.allclose(res.truth[ok], c[:, ok].mean(axis=0))


def test_a_source_with_few_claims_is_not_favoured() -> None:
    """Summed losses would give a source that claims three bins a huge weight; per-claim mean
    losses do not."""
    truth, c = claims(6, 0, seed=3)
    rng = np.random.default_rng(9)
    sparse = np.full(truth.size, np.nan)
    idx = rng.choice(truth.size, 3, replace=False)
    sparse[idx] = truth[idx] + rng.normal(0, 1.5, 3)
    res = discover_truth(np.vstack([c, sparse]), "crh")
    assert res.weights[-1] < 1.5 * np.median(res.weights[:-1])


def test_spread_floor_prevents_division_by_zero_where_claims_agree() -> None:
    c = np.tile(np.linspace(-1, 1, 50), (5, 1))  # every source says exactly the same
    res = discover_truth(c, "crh", spread_floor=0.05)
    assert np.all(np.isfinite(res.weights))
    assert np.allclose(res.truth, c[0])
    assert np.all(res.spread >= 0.05)


def test_mean_and_median_are_selectable_and_unweighted() -> None:
    _, c = claims(4, 1)
    for m in ("mean", "median"):
        r = discover_truth(c, m)
        assert r.method == m and np.all(r.weights == 1.0)


def test_unclaimed_objects_stay_nan_and_bad_input_is_refused() -> None:
    c = np.full((4, 10), np.nan)
    c[:, :5] = 1.0
    r = discover_truth(c, "crh")
    assert np.all(np.isnan(r.truth[5:])) and np.allclose(r.truth[:5], 1.0)
    with pytest.raises(ValueError):
        discover_truth(np.zeros(5), "crh")
    with pytest.raises(ValueError):
        discover_truth(c, "bogus")  # type: ignore[arg-type]
