"""The paper's error measures, computed per metre of road.

AE: |estimate - truth| at every metre where both exist. GE: the error in the change of grade
over 10 m, |(e(x + 10) - e(x)) - (t(x + 10) - t(x))|. Both in degrees; reported as the 50th and
90th percentiles over all evaluated metres (Fig. 12).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

GE_DISTANCE_M = 10.0


@dataclass
class ErrorSample:
    """Errors collected over many segments (one value per metre of road)."""

    ae: list[np.ndarray] = field(default_factory=list)
    ge: list[np.ndarray] = field(default_factory=list)
    evaluated_m: float = 0.0
    travelled_m: float = 0.0

    def add(self, estimate_deg: np.ndarray, truth_deg: np.ndarray, step_m: float = 1.0) -> None:
        """Add one segment: estimate and truth on the same grid of `step_m` (1 m)."""
        e = np.asarray(estimate_deg, float)
        t = np.asarray(truth_deg, float)
        ok = np.isfinite(e) & np.isfinite(t)
        self.ae.append(np.abs(e - t)[ok])
        k = round(GE_DISTANCE_M / step_m)
        if e.size > k:
            de = e[k:] - e[:-k]
            dt = t[k:] - t[:-k]
            okg = np.isfinite(de) & np.isfinite(dt)
            self.ge.append(np.abs(de - dt)[okg])
        self.evaluated_m += float(ok.sum()) * step_m
        self.travelled_m += float(np.isfinite(t).sum()) * step_m

    def merge(self, other: ErrorSample) -> None:
        self.ae += other.ae
        self.ge += other.ge
        self.evaluated_m += other.evaluated_m
        self.travelled_m += other.travelled_m

    def _cat(self, parts: list[np.ndarray]) -> np.ndarray:
        return np.concatenate(parts) if parts else np.zeros(0)

    @property
    def ae_all(self) -> np.ndarray:
        return self._cat(self.ae)

    @property
    def ge_all(self) -> np.ndarray:
        return self._cat(self.ge)

    def summary(self) -> dict[str, float | None]:
        ae, ge = self.ae_all, self.ge_all

        def pct(x: np.ndarray, q: float) -> float | None:
            return float(np.percentile(x, q)) if x.size else None

        return {
            "ae50_deg": pct(ae, 50),
            "ae90_deg": pct(ae, 90),
            "ae_mean_deg": float(ae.mean()) if ae.size else None,
            "ge50_deg": pct(ge, 50),
            "ge90_deg": pct(ge, 90),
            "evaluated_m": self.evaluated_m,
            "coverage": self.evaluated_m / self.travelled_m if self.travelled_m else None,
        }
