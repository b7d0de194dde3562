"""The baselines the paper compares against (Sec. 5.1).

- DEM ("Google Elevation" in the paper): grade from the DEM along the map-matched path, Eq. 6.
- 3RD (Yang et al. 2016): a complementary filter, low-passed accelerometer pitch (with the
  speed-based compensation of Eq. 2-5) plus high-passed integrated gyroscope pitch (Eq. 1), the
  gyroscope drift assumed constant and re-measured whenever the vehicle is stationary
  (Sec. 5.2). The magnetometer constrains heading, not pitch, so it does not enter the pitch.
  The cut-off is a parameter; `THIRD_CUTOFF_HZ` was chosen as the best of a grid on the tuning
  seeds (see docs/evaluation.md), i.e. the baseline gets its best setting, and the filter runs
  zero-phase offline, which only helps it.
"""

from __future__ import annotations

import numpy as np

from app.estimation.pitch import accel_pitch
from app.estimation.preprocess import lowpass_slow

THIRD_CUTOFF_HZ = 0.05
# Eq. 6's distance D for the DEM baseline: two postings of a 30 m DEM, the scale at which the
# paper's "Google Elevation" profile resolves the road. Longer D trades the profile's shape for
# a smaller AE on smooth roads (bench/tune_baselines.py: AE90 falls from 3.4 deg at 60 m to
# 1.3 deg at 600 m on the tuning seeds, the grade becoming a segment's mean), so the report
# also shows the DEM smoothed over DEM_SMOOTH_WINDOW_M.
DEM_BASELINE_WINDOW_M = 60.0
DEM_SMOOTH_WINDOW_M = 300.0


def third_pitch_deg(signals: object, cutoff_hz: float = THIRD_CUTOFF_HZ) -> np.ndarray:
    """3RD's pitch (deg) per sample of a trip processed with keep_signals=True."""
    ex = signals.extras  # type: ignore[attr-defined]
    veh = ex["vehicle"]
    raw = ex["gyro_vehicle_raw"]
    al = ex["alignment"]
    rate = veh.rate_hz
    n = raw.shape[0]
    # constant drift, re-estimated at each stop and applied until the next one
    bias = np.zeros(n)
    current = 0.0
    last = 0
    for s0, s1 in al.stops:
        bias[last:s0] = current
        current = float(raw[s0:s1, 0].mean())
        bias[s0:s1] = current
        last = s1
    bias[last:] = current
    w = raw[:, 0] - bias
    w[veh.stationary] = 0.0
    theta_g = np.degrees(np.cumsum(w) / rate)  # Eq. 1
    theta_a = accel_pitch(veh)  # Eq. 2-5
    return theta_g + lowpass_slow(theta_a - theta_g, cutoff_hz, rate)
