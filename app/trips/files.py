"""Trip files and bodies as JSON bytes: read, gunzipped within limits, and the error every
problem with a trip is reported as. No numpy here (nor anything heavy): the trip reader process
(`app.trips.reader`) reads and gunzips its first file while its parser's modules import.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from app.trips.inflate import ERRORS as INFLATE_ERRORS
from app.trips.inflate import gzip_decompressobj


class TripError(ValueError):
    """A trip that cannot be used, with the JSON path of the offending field."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


@dataclass(frozen=True)
class TripLimits:
    """Bounds a trip must respect (they protect the service as much as the estimator).

    Attributes
    ----------
    max_samples_per_stream : samples in any one stream (6 h at 400 Hz by default).
    max_decompressed_bytes : size of the JSON document after gzip decompression.
    min_imu_samples, min_imu_duration_s : shortest usable accelerometer/gyroscope stream.
    min_gps_fixes : fewest GNSS fixes.
    max_bad_fraction : largest share of non-finite, duplicated or out-of-order samples that is
        repaired by dropping or sorting; above it the trip is rejected (the barometer stream is
        dropped instead). The same share bounds the barometer samples dropped as out of range
        or as spikes.
    min_barometer_samples, min_barometer_duration_s : shortest barometer stream kept.
    barometer_spike_hpa : smallest departure from the running median (hPa) that can be a spike;
        ~4 m of height, which no car climbs and descends again within a few samples.
    barometer_stuck_s, barometer_stuck_moved_m : a barometer reading exactly the same value for
        this long while the vehicle covers this distance has stopped measuring.
    """

    max_samples_per_stream: int = 6 * 3600 * 400
    max_decompressed_bytes: int = 1 << 30
    min_imu_samples: int = 200
    min_imu_duration_s: float = 30.0
    min_gps_fixes: int = 10
    max_bad_fraction: float = 0.05
    max_id_length: int = 128
    min_barometer_samples: int = 10
    min_barometer_duration_s: float = 30.0
    barometer_spike_hpa: float = 0.5
    barometer_stuck_s: float = 60.0
    barometer_stuck_moved_m: float = 300.0


DEFAULT_LIMITS = TripLimits()


def read_trip_file(path: str | Path, limits: TripLimits = DEFAULT_LIMITS) -> bytes:
    """A trip file's JSON document as bytes: read, and gunzipped when it starts with gzip's
    magic number (within `limits.max_decompressed_bytes`). No parsing: the file read and
    inflate both release the GIL, so this can run in a thread beside other work
    (`app.trips.prefetch`)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise TripError("file", f"cannot read {p}: {exc.strerror or exc}") from exc
    if data[:2] == b"\x1f\x8b":
        data = decompress_gzip(data, limits.max_decompressed_bytes)
    return data


def decompress_gzip(data: bytes, max_bytes: int) -> bytes:
    """Decompress gzip data, refusing output larger than `max_bytes` (gzip bombs)."""
    d = gzip_decompressobj()
    try:
        out = d.decompress(data, max_bytes + 1)
    except INFLATE_ERRORS as exc:
        raise TripError("body", f"corrupt gzip data: {exc}") from exc
    if len(out) > max_bytes or d.unconsumed_tail:
        raise TripError("body", f"decompressed trip exceeds {max_bytes} bytes")
    if not d.eof:
        raise TripError("body", "truncated gzip data")
    return out
