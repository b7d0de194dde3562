"""The estimator in the situations where real drives show error (issue 9, item 5).

The `situations` scenario's trips loop in the parking lot, take a short steep ramp and turn
tightly at the bottom of a hill, all at walking pace. Two models hold there (docs/method.md):
the drift of the trip-only profile is linear in moving time, not distance (the gyro's residual
bias integrates in time, so a car that creeps gathers more drift per metre), and the
accelerometer's roll is weighted by how well Eq. 3's lateral term V * yaw rate is known (a
speed error in a tight turn is a roll error, which Eq. 1's roll coupling turns into pitch).
The tests score the trip-only profile against the simulator's truth per situation, and bound
each model's effect on constructed signals.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from app.estimation.drift import correct_profile
from app.estimation.params import DriftParams, EstimationParams
from app.estimation.pipeline import estimate_trip
from app.estimation.pitch import VehicleSignals, gyro_pitch, roll_estimate
from app.simulation import generate
from app.simulation.drive import SITUATION_HILL_BOTTOM_TURN, SITUATION_LOT_LOOP, SITUATION_RAMP
from app.trips import parse_trip


def _errors_by_situation(sim, params: EstimationParams) -> dict[int, np.ndarray]:
    """|trip-only grade - true grade| (deg) per situation code, each trip's level removed (its
    median error in normal driving: the level is the height sources' business, not these
    models')."""
    out: dict[int, list[np.ndarray]] = {}
    for st in sim.trips:
        r = estimate_trip(parse_trip(st.doc), None, None, params, keep_signals=True)
        assert r.status == "processed", r.reason
        assert r.track is not None and r.signals is not None
        se = st.series
        t_abs = r.track.time_s + r.signals.t_s[0]
        true = np.interp(t_abs, se["t_s"], se["road_grade_deg"])
        code = se["situation"][np.clip(np.searchsorted(se["t_s"], t_abs), 0, se["t_s"].size - 1)]
        err = r.track.grade_deg - true
        ok = np.isfinite(err)
        err = err - np.median(err[ok & (code == 0)])
        for c in np.unique(code):
            out.setdefault(int(c), []).append(np.abs(err[ok & (code == c)]))
    return {c: np.concatenate(v) for c, v in out.items()}


@pytest.fixture(scope="module")
def errors() -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
    sim = generate("situations", 3)
    new = EstimationParams()
    old = replace(
        new,
        drift=replace(new.drift, track_clock="distance"),
        pitch=replace(new.pitch, roll_speed_sigma_mps=0.0),
    )
    return _errors_by_situation(sim, new), _errors_by_situation(sim, old)


# seed 3 (not a reporting seed), AE90 with the level removed, new (old: drift in distance,
# unweighted roll): normal 0.25 (0.51), lot loop 0.67 (1.13), ramp 0.68 (0.81), hill-bottom
# turn 0.58 (2.58). Per trip the lot loop and the ramp do not always gain (seed 2: 1.08 against
# 0.74 and 0.73 against 0.57, two of its four trips worse); the hill-bottom turn always does.
@pytest.mark.parametrize(
    ("code", "max_ae90_deg", "max_ratio"),
    [
        (SITUATION_LOT_LOOP, 0.9, 1.0),
        (SITUATION_RAMP, 0.9, 1.0),
        (SITUATION_HILL_BOTTOM_TURN, 0.8, 0.5),
    ],
)
def test_the_situations_error_is_bounded_and_smaller_than_with_distance_drift_and_plain_roll(
    errors, code: int, max_ae90_deg: float, max_ratio: float
) -> None:
    new, old = errors
    ae90_new = float(np.quantile(new[code], 0.9))
    ae90_old = float(np.quantile(old[code], 0.9))
    assert ae90_new < max_ae90_deg, (code, ae90_new, ae90_old)
    assert ae90_new < max_ratio * ae90_old, (code, ae90_new, ae90_old)


def test_normal_driving_gains_too(errors) -> None:
    new, old = errors
    assert np.quantile(new[0], 0.9) < 0.8 * np.quantile(old[0], 0.9)


def test_the_drift_is_linear_in_moving_time_where_the_car_creeps() -> None:
    """A residual gyro bias of 0.05 deg/s over a drive that crawls at 1 m/s for 30 m between
    stretches at 12 m/s: in distance the drift has a kink of 12x its slope there, which lines
    with knots every 60 m cannot follow; in moving time it is one line."""
    rng = np.random.default_rng(3)
    step_m = 0.2
    x = (np.arange(3000) + 0.5) * step_m  # 600 m
    speed = np.where((x > 280) & (x < 310), 1.0, 12.0)
    t = np.cumsum(step_m / speed)
    drift = 0.05 * t  # deg
    truth = 2.0 * np.sin(x / 40.0)
    gyro = truth + drift
    xa = (np.arange(300) + 0.5) * 2.0
    ta = np.interp(xa, x, t)
    true_a = np.interp(xa, x, truth)
    anchors = true_a + rng.normal(0.0, 0.3, xa.size)
    g2 = gyro.reshape(-1, 10).mean(axis=1)
    params = DriftParams()
    in_time = correct_profile(gyro, x, anchors, xa, g2, 600.0, params, t, ta)
    in_distance = correct_profile(gyro, x, anchors, xa, g2, 600.0, params)
    assert in_time is not None and in_distance is not None
    slow = (x > 270) & (x < 320)
    err_time = np.abs(in_time - truth)[slow].max()
    err_distance = np.abs(in_distance - truth)[slow].max()
    assert err_time < 0.2, err_time
    assert err_distance > 2 * err_time, (err_time, err_distance)


def test_the_roll_holds_in_a_tight_turn_with_a_speed_error() -> None:
    """A right-angle-and-more turn at the bottom of a hill: 6 s at 0.4 rad/s (137 deg) and
    2.5 m/s, the speed read 0.3 m/s high. The unweighted accelerometer roll is off by
    0.3 * 0.4 / g = 0.7 deg in the turn, which Eq. 1's roll coupling turns into pitch (0.7 deg
    x 2.4 rad = 1.7 deg at most); weighted, the roll comes from the gyro and the straight driving
    either side."""
    rate = 200.0
    t = np.arange(0.0, 40.0, 1.0 / rate)
    n = t.size
    turning = (t > 15.0) & (t < 21.0)
    yaw_rate = np.where(turning, 0.4, 0.0)  # rad/s, clockwise positive (a right turn)
    v_true = np.full(n, 2.5)
    a_lat = v_true * yaw_rate
    body_roll = np.radians(0.9) * a_lat  # rad
    g = 9.80665
    f = np.column_stack(
        [a_lat * np.cos(body_roll) - g * np.sin(body_roll), np.zeros(n), g * np.cos(body_roll)]
    )
    w = np.zeros((n, 3))
    w[:, 2] = -yaw_rate
    w[:, 1] = np.gradient(body_roll, 1.0 / rate)
    w[:, 0] = -w[:, 2] * np.tan(body_roll)  # the body's pitch stays 0 (Eq. 1 with roll)
    v_read = v_true + 0.3
    sig = VehicleSignals(
        t, rate, f, w, v_read, np.zeros(n), v_read * yaw_rate, np.zeros(n, dtype=bool)
    )
    exact = np.abs(gyro_pitch(sig, body_roll)).max()
    assert exact < 0.01, exact
    plain = roll_estimate(sig, 2.0, 0.0)
    weighted = roll_estimate(sig, 2.0, 0.2, 0.2)
    err_plain = np.degrees(np.abs(plain - body_roll)[turning]).mean()
    err_weighted = np.degrees(np.abs(weighted - body_roll)[turning]).mean()
    assert err_plain > 0.4, err_plain
    assert err_weighted < 0.6 * err_plain, (err_plain, err_weighted)
    # the pitch it couples in (the road is level: the truth is 0)
    pitch_plain = np.abs(gyro_pitch(sig, plain)).max()
    pitch_weighted = np.abs(gyro_pitch(sig, weighted)).max()
    assert pitch_plain > 0.8, pitch_plain
    assert pitch_weighted < 0.6 * pitch_plain, (pitch_plain, pitch_weighted)


def _creeping_pass(direction: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A 600 m pass on the segment's grids (20 cm profile, 2 m anchors), driven `direction`
    along the geometry: 12 m/s except 30 m crept at 1 m/s, a residual gyro bias of 0.05 deg/s.
    Returns (gyro_deg, moving_time_s, anchor_deg, truth_deg) in the geometry direction."""
    rng = np.random.default_rng(5)
    step_m = 0.2
    x = (np.arange(3000) + 0.5) * step_m
    travel = x if direction > 0 else 600.0 - x  # metres driven when the car is at x
    speed = np.where((travel > 280) & (travel < 310), 1.0, 12.0)
    order = np.argsort(travel)
    t = np.empty_like(x)
    t[order] = np.cumsum(step_m / speed[order])
    truth = 2.0 * np.sin(x / 40.0)
    # the gyro's drift is in the travel direction's pitch; in the geometry direction its sign
    # turns with the grade's
    gyro = truth + direction * 0.05 * t
    xa = (np.arange(300) + 0.5) * 2.0
    anchors = np.interp(xa, x, truth) + rng.normal(0.0, 0.3, xa.size)
    return gyro, t, anchors, truth


@pytest.mark.parametrize("direction", [1, -1])
def test_a_pass_drift_is_linear_in_moving_time_either_way_along_the_segment(
    direction: int,
) -> None:
    """The passes on road segments (Indiv-Prof, Agg-Anch-Prof) use the trip track's drift in
    moving time (`drift_corrected_pass`): on a pass driven against the geometry the moving time
    runs backwards along the grid, and the fit must still follow the creep's kink."""
    from app.estimation.passes import drift_corrected_pass

    gyro, t, anchors, truth = _creeping_pass(direction)
    params = EstimationParams()
    in_time = drift_corrected_pass(gyro, 0, 0.2, t, direction, anchors, 0, 2.0, 600.0, params)
    distance = replace(params, drift=replace(params.drift, pass_clock="distance"))
    in_distance = drift_corrected_pass(gyro, 0, 0.2, t, direction, anchors, 0, 2.0, 600.0, distance)
    no_clock = drift_corrected_pass(gyro, 0, 0.2, None, direction, anchors, 0, 2.0, 600.0, params)
    assert in_time is not None and in_distance is not None and no_clock is not None
    x = (np.arange(gyro.size) + 0.5) * 0.2
    travel = x if direction > 0 else 600.0 - x
    slow = (travel > 270) & (travel < 320)
    err_time = np.abs(in_time - truth)[slow].max()
    err_distance = np.abs(in_distance - truth)[slow].max()
    assert err_time < 0.3, err_time
    assert err_distance > 2 * err_time, (err_time, err_distance)
    # a pass without a moving time (stored before it existed) keeps the paper's lines
    np.testing.assert_allclose(no_clock, in_distance)


def test_the_aggregate_uses_the_passes_moving_time() -> None:
    """Agg-Anch-Prof (Sec. 4.3): two passes creeping over the same 30 m, one each way, against
    the aggregated anchors; with their moving time the aggregate follows the kink, in distance
    it does not."""
    from app.aggregation.segment import aggregate_segment
    from app.estimation.products import PassProduct

    def product(direction: int, trip: str, with_clock: bool) -> PassProduct:
        gyro, t, anchors, _ = _creeping_pass(direction)
        return PassProduct(
            trip_id=trip,
            source_id=trip,
            segment_id="s",
            direction=direction,
            profile_i0=0,
            gyro_deg=gyro.astype(np.float32),
            time_s=t.astype(np.float32),
            indiv_deg=np.full(gyro.size, np.nan, np.float32),
            anchor_i0=0,
            anchor_deg=anchors.astype(np.float32),
            dem_grade_deg=np.full(anchors.size, np.nan, np.float32),
            similarity=np.full(anchors.size, np.nan, np.float32),
            moving_time_s=t.astype(np.float32) if with_clock else None,
        )

    _, _, _, truth = _creeping_pass(1)
    x_pts = np.arange(601) * 1.0
    true_pts = np.interp(x_pts, (np.arange(3000) + 0.5) * 0.2, truth)
    slow = (x_pts > 275) & (x_pts < 315)
    errs = []
    for with_clock in (True, False):
        est = aggregate_segment(
            "s", 600.0, [product(1, "a", with_clock), product(-1, "b", with_clock)]
        )
        assert est is not None
        errs.append(float(np.nanmax(np.abs(est.grade_deg - true_pts)[slow])))
    assert errs[0] < 0.25, errs
    assert errs[1] > 2 * errs[0], errs


def test_the_drift_follows_a_bias_that_changes_within_the_slow_first_minute() -> None:
    """A residual gyro bias that changes within a minute (here 0.15 deg/s decaying over 30 s)
    while the car loops the lot and takes its ramp at 4 m/s before the access road at 12 m/s.
    Eq. 7's knots every 600 m put the first 2 1/2 minutes in one line of moving time (one
    constant bias); knots also every `max_knot_s` of moving time follow it."""
    rng = np.random.default_rng(11)
    step_m = 0.2
    x = (np.arange(10000) + 0.5) * step_m  # 2 km
    speed = np.where(x < 300.0, 4.0, 12.0)
    t = np.cumsum(step_m / speed)
    drift = -0.15 * 30.0 * (1.0 - np.exp(-t / 30.0))  # deg: the bias's integral
    truth = 2.0 * np.sin(x / 40.0)
    gyro = truth + drift
    xa = (np.arange(1000) + 0.5) * 2.0
    ta = np.interp(xa, x, t)
    anchors = np.interp(xa, x, truth) + rng.normal(0.0, 0.3, xa.size)
    g2 = gyro.reshape(-1, 10).mean(axis=1)
    base = replace(DriftParams(), max_knot_s=0.0)
    bounded = replace(DriftParams(), max_knot_s=30.0)
    errs = []
    for params in (base, bounded):
        out = correct_profile(gyro, x, anchors, xa, g2, 2000.0, params, t, ta)
        assert out is not None
        errs.append(float(np.quantile(np.abs(out - truth)[x < 300.0], 0.9)))
    assert errs[1] < 0.25, errs
    assert errs[0] > 2 * errs[1], errs


def test_the_access_road_into_the_corner_is_not_matched_onto_the_loop() -> None:
    # The parking lot's access road (off the map) runs into the loop's first corner at 36-45
    # degrees to both legs, down the hill into the tight turn: without the GNSS course its last
    # 40-50 m each way are matched onto the legs, which gave the passes the access road's grade
    # there (docs/method.md, "Situations where real drives show error", item 4).
    from app.roads import build_network, roads_from_geojson

    sim = generate("situations", 11)
    net = build_network(roads_from_geojson(sim.roads_geojson))
    base = EstimationParams()
    blind = replace(base, matching=replace(base.matching, max_course_diff_deg=0.0))

    def off_network_matched_m(st, params: EstimationParams) -> float:
        r = estimate_trip(parse_trip(st.doc), net, None, params, keep_signals=True)
        assert r.status == "processed", r.reason
        assert r.signals is not None
        m, se = r.signals.extras["match"], st.series
        off = np.interp(r.signals.t_s, se["t_s"], np.isnan(se["loop_s_m"]).astype(float)) > 0.5
        step = np.diff(r.signals.odometer_m, prepend=r.signals.odometer_m[0])
        return float(step[(m.segment_index >= 0) & off].sum())

    for st in sim.trips[:4]:
        assert off_network_matched_m(st, blind) > 60.0
        assert off_network_matched_m(st, base) < 15.0  # the junction's last metres at most
