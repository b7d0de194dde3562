"""Plausibility of an uploaded trip (data poisoning): the core's detectors with the configured
thresholds, and the replay check against the fingerprints of earlier trips in the store.

A fabricated trace is rejected with a reason instead of being aggregated: sensors that repeat
one reading (`flat_fraction`), a track no road vehicle can drive (`kinematic_violations`), or a
copy of a trip already counted (`replay_similarity` of the vibration fingerprints). All of them
run before the core (they are cheap and the core's result would be worthless). The replay
check's candidates are the trips that drove the segments near the trip's GNSS track; it runs
once more, on the fingerprints stored in the meantime only, in the transaction that stores the
results under the segments' locks, so that of two copies processed at once one sees the other.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import TYPE_CHECKING

import numpy as np
import shapely
from sqlalchemy.orm import Session

from app.estimation.plausibility import (
    PlausibilityParams,
    best_replay_match,
    decode_fingerprint,
    encode_fingerprint,
    flat_fraction,
    kinematic_violations,
    phase_fingerprints,
)
from app.store import fingerprints as store_fingerprints
from app.trips import Trip

if TYPE_CHECKING:
    from app.roads import RoadNetwork

# Candidates compared per trip: the most recent trips on its segments. A replay is uploaded
# after its original, usually soon; the bound keeps the check's cost flat as a road gets busy.
MAX_REPLAY_CANDIDATES = 500


def implausible_reason(trip: Trip, params: PlausibilityParams) -> str | None:
    """Why the trip's streams cannot come from a phone in a road vehicle, or None."""
    for name, stream in (("accelerometer", trip.accelerometer), ("gyroscope", trip.gyroscope)):
        flat = flat_fraction(
            stream.t_s,
            stream.xyz,
            window_s=params.flat_window_s,
            tolerance=params.flat_tolerance,
        )
        if flat > params.max_flat_fraction:
            return (
                f"streams.{name}: the readings are exactly constant in {flat:.0%} of the "
                f"{params.flat_window_s:g} s windows; a live sensor always shows noise"
            )
    gps = trip.gps
    kv = kinematic_violations(
        gps.t_s,
        gps.lat_deg,
        gps.lon_deg,
        gps.speed_mps,
        max_speed_mps=params.max_speed_mps,
        max_accel_mps2=params.max_accel_mps2,
        max_jerk_mps3=params.max_jerk_mps3,
    )
    allowed_s = max(params.max_violation_s, params.max_violation_fraction * kv.duration_s)
    if kv.speed_s > allowed_s:
        return (
            f"streams.gps: {kv.speed_s:.0f} s faster than {params.max_speed_mps:g} m/s (up to "
            f"{kv.max_speed_mps:.0f} m/s): not a road vehicle"
        )
    if kv.accel_s > allowed_s:
        return (
            f"streams.gps: {kv.accel_s:.0f} s of acceleration or braking beyond "
            f"{params.max_accel_mps2:g} m/s^2: not a road vehicle"
        )
    if kv.jerk_s > allowed_s:
        return (
            f"streams.gps: {kv.jerk_s:.0f} s of jerk beyond {params.max_jerk_mps3:g} m/s^3: "
            "not a road vehicle"
        )
    return None


@dataclass(frozen=True)
class TripFingerprint:
    """A trip's fingerprint (phase 0, the one stored) and its phase variants (compared)."""

    rate_hz: float
    variants: list[np.ndarray]

    @property
    def stored(self) -> bytes:
        return encode_fingerprint(self.variants[0])


def fingerprint_trip(trip: Trip, params: PlausibilityParams) -> TripFingerprint:
    acc = trip.accelerometer
    rate = params.fingerprint_rate_hz
    return TripFingerprint(rate, phase_fingerprints(acc.t_s, acc.xyz, rate_hz=rate))


def segments_near_track(network: RoadNetwork | None, trip: Trip, radius_m: float) -> set[str]:
    """Ids of the segments within `radius_m` of any GNSS fix: where a replay of this trip's
    original would have passes (the matcher's search radius covers every segment it matches)."""
    if network is None or not len(network):
        return set()
    x, y = network.projection.to_xy(trip.gps.lon_deg, trip.gps.lat_deg)
    _, hits = network.tree.query(shapely.points(x, y), predicate="dwithin", distance=radius_m)
    return {network.segments[int(i)].segment_id for i in np.unique(hits)}


def replay_reason(
    session: Session,
    trip_id: str,
    fp: TripFingerprint,
    segment_ids: set[str],
    params: PlausibilityParams,
    *,
    stored_since: datetime | None = None,
) -> str | None:
    """Why the trip is a copy of one stored (since `stored_since`, if given), or None."""
    candidates = store_fingerprints.candidate_fingerprints(
        session, sorted(segment_ids), trip_id, MAX_REPLAY_CANDIDATES, stored_since=stored_since
    )
    for _other, rate_hz, blob in candidates:
        if rate_hz != fp.rate_hz:
            continue  # stored with another configuration: not comparable bin for bin
        match = best_replay_match(
            decode_fingerprint(blob),
            fp.variants,
            rate_hz=fp.rate_hz,
            min_overlap_s=params.replay_min_overlap_s,
        )
        if match.similarity >= params.replay_min_similarity:
            # the other trip's id is not named: it may belong to another device
            return (
                f"the sensor streams replay a trip uploaded earlier (similarity "
                f"{match.similarity:.2f} over {match.overlap_s:.0f} s); a copy is not counted "
                "twice"
            )
    return None
