"""Truth discovery over continuous claims: CRH, GTM, CATD, and plain mean/median.

Claims are a dense (n_sources, n_objects) array with NaN where a source says nothing about an
object (here: a source is a trip, an object a 2 m or 20 cm bin of a road segment).

- CRH (Li et al., SIGMOD 2014, "Resolving conflicts in heterogeneous data by truth discovery
  and source reliability estimation"): alternate truth = weighted mean and
  w_k = -log(loss_k / sum(loss)), with the loss normalised per object by its spread.
- GTM (Zhao & Han, QDB 2012, "A probabilistic model for estimating real-valued truth from
  conflicting sources"): Gaussian claims with per-source variance under an inverse-gamma prior.
- CATD (Li et al., VLDB 2015, "A confidence-aware approach for truth discovery on long-tail
  data"): w_k = chi2_{alpha/2}(n_k) / sum of squared errors (the upper confidence bound of the
  source's precision), which does not trust sources with few claims.

Known traps, handled for all weighted methods:
- with two sources a weighted method cannot tell which is better: fall back to the mean;
- summed losses favour sources that claim little: losses are per-claim means (CRH);
- a bin whose claims agree perfectly would make normalised losses explode: the per-object
  spread is floored at a physical value (`spread_floor`);
- weights are learned only from objects that at least `min_sources` sources claim.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

Method = Literal["crh", "gtm", "catd", "mean", "median"]


@dataclass
class TruthResult:
    """truth, spread, n_obs : (n_objects,) estimate (NaN where unclaimed), weighted spread of
    the claims around it (floored), number of claims. weights : (n_sources,)."""

    truth: np.ndarray
    spread: np.ndarray
    n_obs: np.ndarray
    weights: np.ndarray
    iterations: int
    method: str


def _weighted_mean(x0: np.ndarray, mf: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted mean per object; x0 holds 0 where mf (the claim mask as float) is 0."""
    den = w @ mf
    out = np.full(x0.shape[1], np.nan)
    ok = den > 0
    out[ok] = (w @ x0)[ok] / den[ok]
    return out


def _spread(
    x0: np.ndarray, mf: np.ndarray, truth: np.ndarray, w: np.ndarray, floor: float
) -> np.ndarray:
    t = np.nan_to_num(truth)
    d2 = (x0 - t[None, :]) ** 2 * mf
    den = w @ mf
    var = np.zeros(x0.shape[1])
    ok = den > 0
    var[ok] = (w @ d2)[ok] / den[ok]
    return np.maximum(np.sqrt(var), floor)


def discover_truth(
    claims: np.ndarray,
    method: Method = "crh",
    spread_floor: float = 0.05,
    min_sources: int = 3,
    max_iterations: int = 20,
    tol: float = 1e-6,
) -> TruthResult:
    """Aggregate claims (n_sources, n_objects) into one value per object.

    Parameters
    ----------
    claims : NaN where a source has no claim.
    spread_floor : lower bound of the per-object spread (same unit as the claims).
    min_sources : objects with fewer sources do not inform the weights.
    """
    claims = np.asarray(claims, dtype=float)
    if claims.ndim != 2:
        raise ValueError("claims must be a (n_sources, n_objects) array")
    mask = np.isfinite(claims)
    mf = mask.astype(float)
    x0 = np.where(mask, claims, 0.0)
    n_src, _ = claims.shape
    n_obs = mask.sum(axis=0)
    ones = np.ones(n_src)
    if method not in ("crh", "gtm", "catd", "mean", "median"):
        raise ValueError(f"unknown truth-discovery method {method!r}")
    if method == "median" and n_src:
        truth = np.full(claims.shape[1], np.nan)
        has = n_obs > 0
        truth[has] = np.nanmedian(np.where(mask[:, has], claims[:, has], np.nan), axis=0)
        return TruthResult(
            truth, _spread(x0, mf, truth, ones, spread_floor), n_obs, ones, 0, method
        )
    informative = n_obs >= max(min_sources, 3)
    claims_per_source = mf @ informative.astype(float)
    active = claims_per_source > 0
    truth = _weighted_mean(x0, mf, ones)
    if method == "mean" or active.sum() < 3:
        # plain averaging, or two (or fewer) sources: no way to tell who is right
        return TruthResult(
            truth, _spread(x0, mf, truth, ones, spread_floor), n_obs, ones, 0, "mean"
        )
    mi = mf * informative[None, :]
    w = ones.copy()
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007 (the count is reported)
        t = np.nan_to_num(truth)
        d2 = (x0 - t[None, :]) ** 2 * mi
        if method == "crh":
            sd = _spread(x0, mf, truth, ones, spread_floor)
            loss = np.zeros(n_src)
            loss[active] = (d2[active] / (sd * sd)[None, :]).sum(axis=1) / claims_per_source[active]
            total = float(loss[active].sum())
            w_new = np.empty(n_src)
            w_new[active] = -np.log(np.clip(loss[active] / max(total, 1e-12), 1e-12, 1.0))
            w_new[~active] = float(np.median(w_new[active]))  # no informative claim: typical weight
            w_new = np.maximum(w_new, 1e-3)
        elif method == "catd":
            sq = d2.sum(axis=1)
            n_k = np.maximum(claims_per_source, 1.0)
            # the chi-squared 2.5 % quantile with n_k degrees of freedom, as scipy.stats.chi2
            # computes it (scipy.stats itself takes a second or two to import; scipy.special
            # most of one, so only this method pays for it)
            from scipy.special import gammaincinv

            chi = 2.0 * gammaincinv(n_k / 2.0, 0.025)
            w_new = np.empty(n_src)
            w_new[active] = chi[active] / np.maximum(sq[active], spread_floor**2 * n_k[active])
            w_new[~active] = float(np.median(w_new[active]))
        else:  # gtm
            # inverse-gamma prior on each source's variance, worth a few claims of 4x the floor
            alpha, beta = 2.0, 2.0 * (4 * spread_floor) ** 2
            var = (2 * beta + d2.sum(axis=1)) / (2 * (alpha + 1) + claims_per_source)
            w_new = 1.0 / var
        w_new = w_new / w_new.mean()
        truth_new = _weighted_mean(x0, mf, w_new)
        fin = np.isfinite(truth_new)
        delta = float(np.max(np.abs(truth_new[fin] - truth[fin]))) if fin.any() else 0.0
        truth, w = truth_new, w_new
        if delta < tol:
            break
    return TruthResult(truth, _spread(x0, mf, truth, w, spread_floor), n_obs, w, it, method)
