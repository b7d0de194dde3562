"""The ends of a trip-only profile on a real Sensor Logger drive (Android, Pune, 268 s, no
stop): the phone is handled for the first seconds (up to 300 deg/s while it is put into its
holder) and the car creeps away. Before issue 9 the profile's first metre read +30 deg (an
earlier build -19.7 deg); every bin must now be one the data supports."""

from __future__ import annotations

import numpy as np
from shared_data import require_shared

from app.estimation.pipeline import estimate_trip
from app.importers import import_sensorlogger
from app.trips import parse_trip


def test_the_profile_of_a_real_drive_starts_and_ends_where_the_data_supports_it() -> None:
    trip = parse_trip(import_sensorlogger(require_shared("sensorlogger-android-pune")).trip)
    res = estimate_trip(trip)
    assert res.status == "processed", res.reason
    assert res.track is not None
    g, x = res.track.grade_deg, res.track.distance_m
    ok = np.flatnonzero(np.isfinite(g))
    assert ok.size > 0.5 * g.size
    # the handling at the start is left out (it is over 2-4 m into the odometer)
    assert x[ok[0]] > 2.0
    assert any("handled" in n for n in res.notes)
    head, tail = g[ok[:50]], g[ok[-50:]]  # the first and last 10 m
    print(f"\npune first 10 m {np.round(head[::10], 2)}, last 10 m {np.round(tail[::10], 2)}")
    assert np.all(np.abs(head) < 8.0)
    assert np.all(np.abs(tail) < 16.0)
    # a street grade everywhere (the old first metre was +30 deg)
    assert np.nanmax(np.abs(g)) < 20.0
    # the level comes from the phone's own GNSS altitude
    assert res.offset_method == "heights" and "gnss" in res.level_sources
