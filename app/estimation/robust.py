"""Textbook constants of the robust fits (drift, offset, GNSS speed outliers)."""

from __future__ import annotations

import numpy as np

MAD_TO_SIGMA = 1.4826  # median absolute deviation -> standard deviation (Gaussian errors)
TUKEY_C = 4.685  # Tukey biweight tuning constant: 95 % efficiency under Gaussian errors


def mad_sigma(residuals: np.ndarray) -> float:
    """Robust standard deviation of `residuals` (1-D): MAD_TO_SIGMA * median |r - median r|."""
    return MAD_TO_SIGMA * float(np.median(np.abs(residuals - np.median(residuals))))
