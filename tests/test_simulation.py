"""The simulator as a physical model: the drive, the car's kinematics, the truth and the
symmetries every accuracy figure rests on (the sensors' error terms: test_simulation_sensors).

One small world (the `small` scenario's 2.5 km loop), one lap driven each way; the phone's
vibration is switched off where a test compares exact physics, so tolerances are those of
floating point or of the simulator's own numerical steps.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest
import shapely
from scipy.spatial.transform import Rotation
from synthetic import PERFECT_PHONE

from app.simulation.drive import LANE_OFFSET_M, Motion, TripPath, build_trip_path, drive
from app.simulation.fleet import _roads_geojson, _truth
from app.simulation.scenarios import DRIVERS, PHONES, VEHICLES, FleetConfig, get_scenario
from app.simulation.sensors import phone_imu
from app.simulation.truth import Truth
from app.simulation.vehicle import Kinematics, MountModel, simulate_kinematics
from app.simulation.world import LOOP_STEP_M, World, build_world
from app.trips.model import GRAVITY_MPS2

SCENARIO = get_scenario("small")
DRIVER = DRIVERS[1]
VEHICLE = VEHICLES[0]
MOUNT = Rotation.from_euler("zyx", [30.0, 10.0, -80.0], degrees=True)


def _mount(rotation: Rotation = MOUNT) -> MountModel:
    """A firm holder without vibration (the band noise would otherwise blur exact physics)."""
    return MountModel(rotation, 0.02, 10.0, 0.3, 0.0, [])


@dataclass
class Lap:
    path: TripPath
    motion: Motion
    kin: Kinematics


@pytest.fixture(scope="module")
def world() -> World:
    return build_world(SCENARIO.world, np.random.default_rng(5))


@pytest.fixture(scope="module")
def truth(world: World) -> Truth:
    return _truth(world, _roads_geojson(world))


def _lap(world: World, direction: int) -> Lap:
    # the same seeds both ways: the same stops and parking spots, driven in opposite directions
    path = build_trip_path(world, direction, SCENARIO.fleet, np.random.default_rng(1))
    motion = drive(path, DRIVER, 20.0, np.random.default_rng(2))
    kin = simulate_kinematics(path, motion, VEHICLE, _mount(), np.random.default_rng(3))
    return Lap(path, motion, kin)


@pytest.fixture(scope="module")
def forward(world: World) -> Lap:
    return _lap(world, +1)


@pytest.fixture(scope="module")
def reverse(world: World) -> Lap:
    return _lap(world, -1)


# --- the drive ----------------------------------------------------------------------------


def test_speed_is_the_derivative_of_distance_and_acceleration_that_of_speed(forward: Lap) -> None:
    m = forward.motion
    dt = float(m.t_s[1] - m.t_s[0])
    assert np.allclose(np.diff(m.t_s), dt)
    # central differences of the distance give the speed (to the integration's O(dt^2))
    assert np.max(np.abs(np.gradient(m.s_m, m.t_s) - m.v_mps)[1:-1]) < 1e-3
    # integrating the acceleration gives back the speed over the whole lap (~300 s)
    dv = np.concatenate(([0.0], np.cumsum(0.5 * (m.a_mps2[1:] + m.a_mps2[:-1]) * dt)))
    assert np.max(np.abs(m.v_mps[0] + dv - m.v_mps)) < 2e-3
    assert (m.v_mps >= 0).all() and (np.diff(m.s_m) >= 0).all()
    assert m.s_m[-1] == pytest.approx(forward.path.s_m[-1], abs=3.0)  # parked at the lot


def test_acceleration_stays_within_the_drivers_limits(forward: Lap) -> None:
    a = forward.motion.a_mps2
    # the IDM never asks for more than a_max, and the actuator lag cannot overshoot it
    assert a.max() <= DRIVER.max_acc_mps2 + 1e-3
    assert a.max() > 0.8 * DRIVER.max_acc_mps2  # pulling away from stops reaches it
    assert a.min() >= -7.0 - 1e-3  # the hardest braking the model allows
    # jerk is bounded by the first-order lag: |da/dt| <= (a_max + 7) / tau
    jerk = np.gradient(a, forward.motion.t_s)
    assert np.percentile(np.abs(jerk), 99.9) < (DRIVER.max_acc_mps2 + 7.0) / DRIVER.actuator_lag_s


def test_the_car_rests_in_the_lot_then_stops_at_every_stop_line(forward: Lap) -> None:
    m, path = forward.motion, forward.path
    # (the upsampling's 1 s smoothing of the speed reaches half a second into the rest)
    assert (m.v_mps[m.t_s < 19.0] == 0).all() and (m.s_m[m.t_s < 19.0] == 0).all()
    assert len(path.stops) > 4
    for s_stop, dwell in path.stops[:-1]:
        # halted within 2.5 m before the stop line for the dwell time (plus the last crawl)
        near = (m.s_m > s_stop - 3.0) & (m.s_m <= s_stop + 0.1)
        assert m.v_mps[near].min() < 1e-6, s_stop
        halted_s = (near & (m.v_mps < 0.1)).sum() * (m.t_s[1] - m.t_s[0])
        assert dwell <= halted_s <= dwell + 0.5, s_stop


# --- positions and odometer -----------------------------------------------------------------


def test_the_car_drives_in_the_right_lane_of_its_path(forward: Lap) -> None:
    k, path = forward.kin, forward.path
    idx = np.arange(0, k.t_s.size, 40)
    pts = shapely.points(k.xy_m[idx, 0], k.xy_m[idx, 1])
    d = shapely.distance(shapely.LineString(path.xy_m), pts)
    assert np.median(np.abs(d - LANE_OFFSET_M)) < 1e-6
    assert np.max(np.abs(d - LANE_OFFSET_M)) < 0.02  # curvature of the centre line
    # on the right: the position sits to the right of the heading at the centre line
    centre = np.column_stack([np.interp(k.s_m[idx], path.s_m, path.xy_m[:, c]) for c in (0, 1)])
    right = np.column_stack([np.cos(k.heading_rad[idx]), -np.sin(k.heading_rad[idx])])
    assert np.allclose(((k.xy_m[idx] - centre) * right).sum(axis=1), LANE_OFFSET_M, atol=1e-9)


def test_odometer_is_the_distance_between_positions(forward: Lap) -> None:
    k, path = forward.kin, forward.path
    step = np.hypot(*np.diff(k.xy_m, axis=0).T)
    ds = np.diff(k.s_m)
    straight = np.interp(k.s_m[1:], path.s_m, np.abs(path.curvature_1pm)) < 2e-4
    sel = straight & (ds > 0.02)
    assert sel.sum() > 10_000
    assert np.median(step[sel] / ds[sel]) == pytest.approx(1.0, abs=1e-6)
    assert np.percentile(np.abs(step[sel] / ds[sel] - 1.0), 99) < 1e-3
    # over the lap the right lane is shorter than the path by the lane offset times the
    # clockwise turning, within the corner cutting of the driven line
    turning_rad = float(np.sum(np.diff(k.heading_rad)))
    expected = k.s_m[-1] - LANE_OFFSET_M * turning_rad
    assert step.sum() == pytest.approx(expected, rel=3e-3)


# --- kinematics: what an ideal phone measures ---------------------------------------------


def test_specific_force_is_acceleration_plus_gravity(forward: Lap) -> None:
    k, path, m = forward.kin, forward.path, forward.motion
    f_world = np.einsum("nij,nj->ni", k.r_world_phone, k.f_phone)
    # at rest in the lot the phone feels gravity only
    rest = m.t_s < 19.0
    assert np.allclose(np.linalg.norm(k.f_phone[rest], axis=1), GRAVITY_MPS2, atol=1e-9)
    # along the direction of travel (3-D tangent) the specific force is a + g sin(theta):
    # the work-energy relation per unit mass, d(v^2 / 2)/dt = v (f . t - g sin theta)
    theta = np.arctan(np.interp(m.s_m, path.s_m, np.gradient(path.z_m, path.s_m)))
    h = k.heading_rad
    tangent = np.column_stack([np.sin(h) * np.cos(theta), np.cos(h) * np.cos(theta), np.sin(theta)])
    along = (f_world * tangent).sum(axis=1)
    assert np.max(np.abs(along - GRAVITY_MPS2 * np.sin(theta) - m.a_mps2)) < 1e-9


def test_gyroscope_integrates_to_the_change_of_heading(forward: Lap) -> None:
    k = forward.kin
    dt = float(k.t_s[1] - k.t_s[0])
    w_world = np.einsum("nij,nj->ni", k.r_world_phone, k.w_phone)
    # heading is clockwise from north, the world's z is up: yaw rate = -d(heading)/dt
    turned = np.cumsum(w_world[:, 2]) * dt
    total = k.heading_rad[-1] - k.heading_rad[0]
    assert abs(total) > 2 * np.pi  # a lap and the turns into and out of the lot
    assert -turned[-1] == pytest.approx(total, abs=np.radians(0.3))
    mid = k.t_s.size // 2
    assert -turned[mid] == pytest.approx(k.heading_rad[mid] - k.heading_rad[0], abs=np.radians(0.3))


# --- the truth ----------------------------------------------------------------------------


def test_truth_grade_is_the_derivative_of_the_road_elevation(world: World, truth: Truth) -> None:
    assert set(truth.roads) == {r.road_id for r in world.roads}
    for road in world.roads:
        t = truth.roads[road.road_id]
        grid = np.arange(t.grade_deg.size) * t.step_m
        assert t.step_m == LOOP_STEP_M
        assert grid[-1] == pytest.approx(road.length_m, abs=LOOP_STEP_M)
        assert np.allclose(t.z_m, np.interp(grid, road.s_m, road.z_m), atol=1e-9)
        # integrating the truth grade along the road gives back its elevation (to a millimetre)
        rise = np.tan(np.radians(0.5 * (t.grade_deg[1:] + t.grade_deg[:-1]))) * t.step_m
        z = t.z_m[0] + np.concatenate(([0.0], np.cumsum(rise)))
        assert np.max(np.abs(z - t.z_m)) < 1e-3, road.road_id
    # the loop is designed within the scenario's grade limit
    loop_grade = np.degrees(np.arctan(np.abs(np.gradient(world.loop.z_m, LOOP_STEP_M))))
    assert 2.0 < loop_grade.max() <= SCENARIO.world.max_grade_deg


def test_the_car_pitches_with_the_truth_grade(world: World, truth: Truth, forward: Lap) -> None:
    k, path = forward.kin, forward.path
    loop_s = _loop_position(path, k.s_m)
    road_ids = world.loop_road_ids
    starts = np.cumsum([0.0] + [truth.roads[r].vertex_s_m[-1] for r in road_ids])
    on = np.isfinite(loop_s) & (loop_s > 10.0) & (loop_s < world.loop.length_m - 10.0)
    true_deg = np.full(k.t_s.size, np.nan)
    for rid, a, b in zip(road_ids, starts[:-1], starts[1:], strict=True):
        sel = on & (loop_s >= a + 5.0) & (loop_s < b - 5.0)
        true_deg[sel] = truth.roads[rid].grade_at(loop_s[sel] - a)
    sel = np.isfinite(true_deg)
    assert sel.mean() > 0.7
    # the wheelbase averages the grade over 2.8 m: equal but for the vertical curves
    err = k.road_pitch_deg[sel] - true_deg[sel]
    assert np.median(np.abs(err)) < 1e-3
    assert np.percentile(np.abs(err), 99) < 0.02


# --- symmetries ---------------------------------------------------------------------------


def _loop_position(path: TripPath, s_m: np.ndarray) -> np.ndarray:
    """Loop distance of path distances `s_m`; NaN off the loop and where the lap wraps."""
    j = np.clip(np.searchsorted(path.s_m, s_m), 1, path.s_m.size - 1)
    a, b = path.loop_s_m[j - 1], path.loop_s_m[j]
    out = np.interp(s_m, path.s_m, path.loop_s_m)
    out[~(np.abs(b - a) <= LOOP_STEP_M)] = np.nan  # also NaN where either end is off the loop
    return out


def _by_loop_position(values: np.ndarray, loop_s: np.ndarray, length_m: float):
    on = np.isfinite(loop_s) & (loop_s > 20.0) & (loop_s < length_m - 20.0)
    pos, first = np.unique(loop_s[on], return_index=True)
    return pos, values[on][first]


def test_a_lap_driven_the_other_way_sees_the_negated_grade(
    world: World, forward: Lap, reverse: Lap
) -> None:
    length = world.loop.length_m
    # the path itself: exactly the negated grade at every loop sample
    pf, pr = forward.path, reverse.path
    xf, gf = _by_loop_position(np.gradient(pf.z_m, pf.s_m), pf.loop_s_m, length)
    xr, gr = _by_loop_position(np.gradient(pr.z_m, pr.s_m), pr.loop_s_m, length)
    assert np.array_equal(xf, xr)
    assert np.array_equal(gf, -gr)
    # and the car's pitch over its wheelbase, wherever the two cars passed
    q = np.arange(30.0, length - 30.0, 5.0)
    pitch = []
    for lap in (forward, reverse):
        loop_s = _loop_position(lap.path, lap.kin.s_m)
        x, p = _by_loop_position(lap.kin.road_pitch_deg, loop_s, length)
        pitch.append(np.interp(q, x, p))
    assert np.abs(pitch[0]).max() > 1.0
    assert np.max(np.abs(pitch[0] + pitch[1])) < 1e-6


def test_a_phone_turned_in_its_holder_measures_the_same_vehicle_frame_signals(
    forward: Lap,
) -> None:
    other = Rotation.from_euler("xyz", [120.0, -40.0, 15.0], degrees=True)
    path, motion = forward.path, forward.motion
    a = simulate_kinematics(path, motion, VEHICLE, _mount(MOUNT), np.random.default_rng(9))
    b = simulate_kinematics(path, motion, VEHICLE, _mount(other), np.random.default_rng(9))
    assert not np.allclose(a.f_phone, b.f_phone, atol=0.1)  # the phones' readings differ
    # body_from_phone applied to each phone's readings: the same vehicle-frame signals
    fa, fb = a.f_phone @ MOUNT.as_matrix().T, b.f_phone @ other.as_matrix().T
    wa, wb = a.w_phone @ MOUNT.as_matrix().T, b.w_phone @ other.as_matrix().T
    assert np.max(np.abs(fa - fb)) < 1e-9
    assert np.max(np.abs(wa - wb)) < 1e-9
    assert np.array_equal(a.body_pitch_deg, b.body_pitch_deg)


def test_a_turned_phone_reads_the_vehicle_frame_signals_up_to_its_white_noise(
    forward: Lap,
) -> None:
    # a phone whose only error is white noise (no bias, scale, cross-axis or drift): whatever
    # its mount, its readings turned into the vehicle frame are the vehicle's signals plus
    # isotropic noise of the datasheet density
    noisy = PHONES["bmi160-class"]  # PERFECT_PHONE is this part without any error
    phone = replace(
        PERFECT_PHONE,
        acc_noise_ug_rthz=noisy.acc_noise_ug_rthz,
        gyro_noise_dps_rthz=noisy.gyro_noise_dps_rthz,
    )
    fleet = FleetConfig(gyro_drift_dps=0.0)
    sigma_acc = phone.acc_noise_ug_rthz * 1e-6 * GRAVITY_MPS2 * np.sqrt(phone.rate_hz / 2.0)
    sigma_gyro = np.radians(phone.gyro_noise_dps_rthz) * np.sqrt(phone.rate_hz / 2.0)
    k = forward.kin
    r_vehicle = MOUNT.as_matrix()  # body_from_phone of the forward lap
    f_body = k.f_phone @ r_vehicle.T
    w_body = k.w_phone @ r_vehicle.T
    for mount, seed in (
        (MOUNT, 21),
        (Rotation.from_euler("xyz", [120.0, -40.0, 15.0], degrees=True), 22),
    ):
        kin = simulate_kinematics(
            forward.path, forward.motion, VEHICLE, _mount(mount), np.random.default_rng(3)
        )
        imu = phone_imu(
            kin,
            phone,
            fleet,
            np.random.default_rng(seed),
            200.0,
            np.zeros(3),
            np.zeros(3),
            mount.as_matrix(),
        )
        body = mount.as_matrix()
        at = [np.interp(imu.t_s, k.t_s, f_body[:, c]) for c in range(3)]
        acc_err = imu.acc @ body.T - np.column_stack(at)
        wt = [np.interp(imu.t_s, k.t_s, w_body[:, c]) for c in range(3)]
        gyro_err = imu.gyro @ body.T - np.column_stack(wt)
        # 60,000 samples: the mean is known to 0.4 sigma / 100, the std to 0.3 %
        np.testing.assert_allclose(acc_err.mean(axis=0) / sigma_acc, 0.0, atol=0.03)
        np.testing.assert_allclose(acc_err.std(axis=0) / sigma_acc, 1.0, atol=0.02)
        np.testing.assert_allclose(gyro_err.mean(axis=0) / sigma_gyro, 0.0, atol=0.03)
        np.testing.assert_allclose(gyro_err.std(axis=0) / sigma_gyro, 1.0, atol=0.02)
