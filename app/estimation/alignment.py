"""Sec. 3.1.2: stationary periods, gyroscope bias, and the phone-to-vehicle rotation R_PC.

z_u (vehicle up, in phone axes) is the mean specific force during the reference stop; y_u
(forward) is the direction of the horizontal specific force during straight accelerations and
decelerations, orthogonalised against z_u; x_u = y_u x z_u (to the right). The gyroscope bias is
measured at every stop and interpolated in time between stops (the paper measures it once; its
drift "changes over the course of a trip", Sec. 3.3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.estimation.filters import moving_mean
from app.estimation.params import AlignmentParams
from app.estimation.products import CalibrationReport


class AlignmentError(ValueError):
    """The trip holds no data to align the phone with the vehicle (the reason says why)."""


@dataclass
class Alignment:
    """Result of the coordinate alignment.

    rotation : (3, 3) rows x_u, y_u, z_u in phone axes: v_vehicle = rotation @ v_phone.
    stops : list of (start, stop) sample index ranges of stationary periods.
    bias_t_s, bias_rps : times (k,) and gyroscope biases (k, 3) measured at the stops.
    """

    rotation: np.ndarray
    stops: list[tuple[int, int]]
    bias_t_s: np.ndarray
    bias_rps: np.ndarray
    report: CalibrationReport

    def gyro_bias(self, t_s: np.ndarray) -> np.ndarray:
        """(n, 3) gyroscope bias at times `t_s` (phone axes), interpolated between stops."""
        out = np.empty((t_s.size, 3))
        for k in range(3):
            out[:, k] = np.interp(t_s, self.bias_t_s, self.bias_rps[:, k])
        return out

    def vehicle_gyro_bias(self, t_s: np.ndarray) -> np.ndarray:
        """(n, 3) the same bias in vehicle axes (rotating k stop values, not n samples)."""
        rotated = self.bias_rps @ self.rotation.T
        out = np.empty((t_s.size, 3))
        # x and y as one complex signal (one search of the knots for both; the same values
        # to an ulp)
        both = np.interp(t_s, self.bias_t_s, rotated[:, 0] + 1j * rotated[:, 1])
        out[:, 0], out[:, 1] = both.real, both.imag
        out[:, 2] = np.interp(t_s, self.bias_t_s, rotated[:, 2])
        return out

    def stationary_mask(self, n: int) -> np.ndarray:
        m = np.zeros(n, dtype=bool)
        for a, b in self.stops:
            m[a:b] = True
        return m


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def find_stationary(
    acc: np.ndarray,
    gyro: np.ndarray,
    speed_mps: np.ndarray | None,
    rate_hz: float,
    params: AlignmentParams,
) -> list[tuple[int, int]]:
    """Stationary periods (sample ranges) at least `min_stationary_s` long.

    Stationary: accelerometer and gyroscope nearly constant over `stationary_window_s` (std
    below `stationary_acc_std_mps2`, `stationary_gyro_std_rps`), and, when a speed is known,
    the vehicle slower than `stationary_speed_mps`. The statistics are computed on 20 Hz
    blocks (block sums of x and x^2 give exact window variances).

    Parameters
    ----------
    acc, gyro : (n, 3) phone-axis signals (m/s^2, rad/s) on a timeline of `rate_hz`.
    speed_mps : (n,) vehicle speed, or None.

    Returns
    -------
    list of (start, stop) sample index ranges.
    """
    n = acc.shape[0]
    blk = max(int(rate_hz // 20), 1)
    nb = n // blk
    if nb < 3:
        return []

    def block_moments(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(nb, 3) block means of x and of x^2: the blocks' samples added in turn (strided
        slices: numpy's mean over a short middle axis is several times slower)."""
        first = x[0 : nb * blk : blk]
        s1, s2 = first.copy(), first * first
        for j in range(1, blk):
            xj = x[j : nb * blk : blk]
            s1 += xj
            s2 += xj * xj
        s1 /= blk
        s2 /= blk
        return s1, s2

    win = max(round(params.stationary_window_s * rate_hz / blk), 3)

    def window_std(x: np.ndarray) -> np.ndarray:
        m1, m2 = block_moments(x)
        m = moving_mean(m1, win, axis=0, mode="nearest")
        mm = moving_mean(m2, win, axis=0, mode="nearest")
        # the norm of the per-axis std (sqrt of the covariance's trace) does not depend on
        # how the phone is oriented
        return np.sqrt(np.clip(mm - m * m, 0.0, None).sum(axis=1))

    still_b = (window_std(acc) < params.stationary_acc_std_mps2) & (
        window_std(gyro) < params.stationary_gyro_std_rps
    )
    still = np.repeat(still_b, blk)
    still = np.concatenate([still, np.full(n - still.size, still_b[-1])])
    if speed_mps is not None:
        still &= speed_mps < params.stationary_speed_mps
    min_len = int(params.min_stationary_s * rate_hz)
    return [(a, b) for a, b in _runs(still) if b - a >= min_len]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-12)


# The calibration report's quality score (it grades the report and changes no estimate): half
# from the reference stop's length, half from how well the forward axis explains the speed
# derivative, discounted when there are few straight accelerations.
_QUALITY_FULL_STOP_S = 10.0  # a reference stop this long scores fully
_QUALITY_NO_STOP = 0.2  # the stop's half without a stop (fallback-mean)
_QUALITY_FULL_FORWARD = 10  # times min_forward_samples for a full forward score


def _quality(
    ref_stop_s: float | None, forward_corr: float, n_forward: int, params: AlignmentParams
) -> float:
    """Calibration quality in [0, 1] (see the constants above)."""
    q_stop = _QUALITY_NO_STOP if ref_stop_s is None else min(ref_stop_s / _QUALITY_FULL_STOP_S, 1.0)
    full = _QUALITY_FULL_FORWARD * params.min_forward_samples
    q_fwd = max(forward_corr, 0.0) * min(n_forward / full, 1.0) ** 0.25
    return float(np.clip(0.5 * q_stop + 0.5 * q_fwd, 0.0, 1.0))


def align(
    t_s: np.ndarray,
    acc: np.ndarray,
    gyro: np.ndarray,
    speed_mps: np.ndarray,
    accel_mps2: np.ndarray,
    rate_hz: float,
    params: AlignmentParams,
    stops: list[tuple[int, int]] | None = None,
) -> Alignment:
    """Estimate R_PC and the gyroscope bias.

    Parameters
    ----------
    t_s : (n,) timeline; acc, gyro : (n, 3) low-passed phone-axis signals.
    speed_mps, accel_mps2 : (n,) vehicle speed and its derivative on the timeline.

    Raises
    ------
    AlignmentError
        when no straight acceleration exists to find the forward axis.
    """
    n = t_s.size
    notes: list[str] = []
    if stops is None:
        stops = find_stationary(acc, gyro, speed_mps, rate_hz, params)
    trim = int(params.stop_trim_s * rate_hz)
    if stops:
        # the reference stop: the first one of at least reference_stop_s (the parking lot,
        # Sec. 5.1), else the longest
        long_enough = [s for s in stops if s[1] - s[0] >= params.reference_stop_s * rate_hz]
        ref = long_enough[0] if long_enough else max(stops, key=lambda s: s[1] - s[0])
        a, b = ref[0] + trim, max(ref[1] - trim, ref[0] + trim + 1)
        z_u = _unit(acc[a:b].mean(axis=0))
        method = "stationary"
        bias_t = np.array([0.5 * (t_s[s0] + t_s[s1 - 1]) for s0, s1 in stops])
        bias = np.array(
            [gyro[s0 + trim : max(s1 - trim, s0 + trim + 1)].mean(axis=0) for s0, s1 in stops]
        )
        stationary_s = float(sum(s1 - s0 for s0, s1 in stops) / rate_hz)
        ref_s = (ref[1] - ref[0]) / rate_hz
    else:
        # Fallback: over a whole drive the vehicle's mean acceleration is ~0, so the mean
        # specific force points up (tilted by the drive's mean grade, an offset that the DEM
        # offset correction removes). The gyro bias is the mean rate off the vertical axis.
        z_u = _unit(acc.mean(axis=0))
        method = "fallback-mean"
        mean_rate = gyro.mean(axis=0)
        bias = (mean_rate - (mean_rate @ z_u) * z_u)[None, :]
        bias_t = np.array([t_s[n // 2]])
        stationary_s = 0.0
        ref_s = 0.0
        notes.append(
            "no stationary period: z_u from the mean specific force, gyro bias from the mean rate"
        )
    # yaw rate about z_u: only the bias's component along z_u is needed
    yaw_rate = gyro @ z_u - np.interp(t_s, bias_t, bias @ z_u)
    straight = (
        (np.abs(yaw_rate) < params.straight_yaw_rate_rps)
        & (np.abs(accel_mps2) > params.min_forward_acc_mps2)
        & (speed_mps > params.forward_min_speed_mps)
    )
    n_fwd = int(straight.sum())
    if n_fwd < params.min_forward_samples:
        raise AlignmentError(
            f"no usable straight acceleration or braking to find the vehicle's forward axis "
            f"({n_fwd / rate_hz:.1f} s found, {params.min_forward_samples / rate_hz:.1f} s needed)"
        )
    h = acc[straight] - np.outer(acc[straight] @ z_u, z_u)
    a_s = accel_mps2[straight]
    y_raw = (a_s[:, None] * h).sum(axis=0) / float((a_s * a_s).sum())
    y_u = _unit(y_raw - (y_raw @ z_u) * z_u)
    x_u = np.cross(y_u, z_u)
    rotation = np.vstack([x_u, y_u, z_u])
    fwd_fit = float(np.corrcoef(h @ y_u, a_s)[0, 1]) if n_fwd > 2 else 0.0
    quality = _quality(ref_s if method == "stationary" else None, fwd_fit, n_fwd, params)
    report = CalibrationReport(
        method=method,
        quality=quality,
        stationary_s=stationary_s,
        n_stops=len(stops),
        forward_samples=n_fwd,
        gyro_bias_rps=tuple(float(v) for v in bias[0]),  # type: ignore[arg-type]
        rotation=rotation.round(6).tolist(),
        notes=notes,
    )
    return Alignment(rotation, stops, bias_t, bias, report)
