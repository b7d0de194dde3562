"""Typed, validated in-memory form of a `roadgrade.trip/v1` trip.

All arrays are float64 numpy arrays. Times are seconds on the trip's own clock (one clock shared
by all streams, UNIX epoch in the contract); every series is strictly increasing in time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SCHEMA = "roadgrade.trip/v1"
GRAVITY_MPS2 = 9.80665


def median_rate_hz(t_s: np.ndarray) -> float:
    """Median sample rate in Hz of (n,) increasing times in seconds (0 for fewer than two)."""
    if t_s.size < 2:
        return 0.0
    return float(1.0 / np.median(np.diff(t_s)))


@dataclass(frozen=True, slots=True)
class Vector3Series:
    """A three-axis sensor stream in the phone's own axes.

    Attributes
    ----------
    t_s : (n,) seconds, strictly increasing.
    xyz : (n, 3) values (m/s^2 for the accelerometer, rad/s for the gyroscope, uT for the
        magnetometer).
    """

    t_s: np.ndarray
    xyz: np.ndarray

    def __len__(self) -> int:
        return int(self.t_s.size)

    @property
    def rate_hz(self) -> float:
        """Median sample rate in Hz."""
        return median_rate_hz(self.t_s)


@dataclass(frozen=True, slots=True)
class GpsSeries:
    """GNSS fixes. Optional columns are NaN where the phone did not report them.

    Attributes
    ----------
    t_s, lat_deg, lon_deg : (n,) time and WGS84 position.
    speed_mps, bearing_deg, accuracy_m, altitude_m : (n,) optional, NaN when absent
        (`accuracy_m` is the horizontal accuracy in metres).
    vertical_accuracy_m : (n,) optional 1-sigma accuracy of `altitude_m` in metres, as Android's
        ``Location.getVerticalAccuracyMeters()`` and iOS's ``CLLocation.verticalAccuracy``
        report it; NaN when absent or invalid. Left out of the constructor, it is all NaN.
    """

    t_s: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    speed_mps: np.ndarray
    bearing_deg: np.ndarray
    accuracy_m: np.ndarray
    altitude_m: np.ndarray
    vertical_accuracy_m: np.ndarray = field(default_factory=lambda: np.empty(0))

    def __post_init__(self) -> None:
        if self.vertical_accuracy_m.size != self.t_s.size:
            if self.vertical_accuracy_m.size:
                raise ValueError("vertical_accuracy_m must have one value per fix")
            # frozen: the all-NaN column for a series built without it
            object.__setattr__(self, "vertical_accuracy_m", np.full(self.t_s.size, np.nan))

    def __len__(self) -> int:
        return int(self.t_s.size)

    @property
    def has_speed(self) -> bool:
        return bool(np.isfinite(self.speed_mps).mean() > 0.5) if self.t_s.size else False


@dataclass(frozen=True, slots=True)
class SpeedSeries:
    """Vehicle speed (OBD-II) in m/s with its time stamps."""

    t_s: np.ndarray
    speed_mps: np.ndarray

    def __len__(self) -> int:
        return int(self.t_s.size)


@dataclass(frozen=True, slots=True)
class BarometerSeries:
    """Air pressure from the phone's barometer (static pressure inside the vehicle).

    Attributes
    ----------
    t_s : (n,) seconds on the trip's clock, strictly increasing.
    pressure_hpa : (n,) pressure in hPa (= mbar), finite and within the plausible range the
        parser enforces (300-1100 hPa: sea level is ~1013, 5,000 m ~540).
    """

    t_s: np.ndarray
    pressure_hpa: np.ndarray

    def __len__(self) -> int:
        return int(self.t_s.size)

    @property
    def rate_hz(self) -> float:
        """Median sample rate in Hz."""
        return median_rate_hz(self.t_s)


@dataclass(frozen=True)
class Trip:
    """One recording of one phone in one vehicle.

    `notes` lists the fixes the parser applied (unit conversions, dropped samples), so that a
    caller can report them; it is empty for a clean file.
    """

    trip_id: str
    device_id: str
    accelerometer: Vector3Series
    gyroscope: Vector3Series
    gps: GpsSeries
    vehicle_id: str | None = None
    phone_model: str | None = None
    magnetometer: Vector3Series | None = None
    obd_speed: SpeedSeries | None = None
    barometer: BarometerSeries | None = None
    notes: tuple[str, ...] = field(default=())

    @property
    def source_id(self) -> str:
        """The data source for truth discovery: one phone in one vehicle."""
        return f"{self.device_id}|{self.vehicle_id or ''}"

    @property
    def t0_s(self) -> float:
        return float(min(self.accelerometer.t_s[0], self.gyroscope.t_s[0]))

    @property
    def t1_s(self) -> float:
        return float(max(self.accelerometer.t_s[-1], self.gyroscope.t_s[-1]))

    @property
    def duration_s(self) -> float:
        return self.t1_s - self.t0_s
