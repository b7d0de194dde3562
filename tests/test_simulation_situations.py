"""The simulator produces the situations where real drives show error (issue 9, item 5).

The `situations` scenario's trips each have a tight loop in the parking lot, a short steep
ramp with a reversal, and a tight turn at the bottom of a hill, labelled per sample in
series["situation"]; the body follows the road's pitch through its suspension mode; and a
misaligned mount couples the body's roll in a tight turn into the phone's pitch.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.simulation import generate, get_scenario
from app.simulation.drive import (
    SITUATION_HILL_BOTTOM_TURN,
    SITUATION_LOT_LOOP,
    SITUATION_NORMAL,
    SITUATION_RAMP,
    build_trip_path,
    drive,
)
from app.simulation.scenarios import DRIVERS, VEHICLES
from app.simulation.vehicle import MountModel, base_excitation, simulate_kinematics
from app.simulation.world import build_world

RATE_HZ = 200.0


@pytest.fixture(scope="module")
def sim():
    return generate("situations", 1)


def test_every_trip_has_each_situation_labelled(sim) -> None:
    for t in sim.trips:
        codes = set(np.unique(t.series["situation"]).tolist())
        assert codes == {
            SITUATION_NORMAL,
            SITUATION_LOT_LOOP,
            SITUATION_RAMP,
            SITUATION_HILL_BOTTOM_TURN,
        }, t.trip_id
        assert t.series["situation"].shape == t.series["t_s"].shape


def test_the_default_scenarios_have_none_of_the_designed_situations() -> None:
    fleet = get_scenario("paper").fleet
    assert fleet.lot_loops == 0 and not fleet.ramps and not fleet.hill_bottom_turn
    assert not fleet.pitch_base_excitation


def test_the_lot_loop_turns_a_full_circle_at_its_radius(sim) -> None:
    for t in sim.trips:
        se, design = t.series, t.meta["situations"]
        on = se["situation"] == SITUATION_LOT_LOOP
        turned_deg = float(np.sum(se["yaw_rate_dps"][on]) / RATE_HZ)
        # heading is clockwise from north: a right turn adds 360 deg (less the first metres,
        # where the driven line eases out of the parking spot)
        expected = 360.0 * design["lot_loop_turn"] * design["lot_loops"]
        assert turned_deg == pytest.approx(expected, abs=25.0)
        # yaw rate = v / R where it drives at speed (the driven line is the lane's, 1.75 m off)
        moving = on & (se["speed_mps"] > 2.0)
        radius = se["speed_mps"][moving] / np.radians(np.abs(se["yaw_rate_dps"][moving]))
        assert np.median(radius) == pytest.approx(design["lot_loop_radius_m"], rel=0.15)
        assert 15.0 - 2.0 <= np.median(radius) <= 25.0 + 2.0
        assert se["speed_mps"][on].max() < 5.0  # at low speed


def test_the_ramp_reaches_its_design_grade_both_ways_over_its_length(sim) -> None:
    for t in sim.trips:
        se, d = t.series, t.meta["situations"]
        assert 6.0 <= abs(d["ramp_grade_deg"]) <= 12.0 and 10.0 <= d["ramp_leg_m"] <= 30.0
        on = se["situation"] == SITUATION_RAMP
        s = se["s_m"][on] - se["s_m"][on][0]
        g = se["road_grade_deg"][on]
        first = np.abs(s - (d["ramp_start_m"] + 0.5 * d["ramp_leg_m"])) < 1.0
        second = np.abs(s - (d["ramp_start_m"] + 1.5 * d["ramp_leg_m"] + d["ramp_top_m"])) < 1.0
        np.testing.assert_allclose(g[first], d["ramp_first_leg_grade_deg"], atol=0.15)
        np.testing.assert_allclose(g[second], d["ramp_second_leg_grade_deg"], atol=0.15)
        assert np.sign(g[first].mean()) != np.sign(g[second].mean())  # the reversal


def _best_lag_samples(x: np.ndarray, y: np.ndarray, lo: int = -40, hi: int = 80) -> int:
    """The shift k (samples) of `y` behind `x` that correlates them best."""

    def corr(k: int) -> float:
        if k >= 0:
            return float(np.corrcoef(x[: x.size - k], y[k:])[0, 1])
        return float(np.corrcoef(x[-k:], y[: y.size + k])[0, 1])

    return max(range(lo, hi), key=corr)


def test_the_body_pitch_never_leads_the_road_on_the_ramp(sim) -> None:
    for t in sim.trips:
        se = t.series
        idx = np.flatnonzero(se["situation"] == SITUATION_RAMP)
        sl = slice(idx[0], idx[-1])
        road = se["road_pitch_deg"][sl]
        body = se["body_pitch_deg"][sl]

        assert (
            _best_lag_samples(road, body) >= 0
        )  # the body follows the road late (by ~0-10 ms through a damped mode)
        # at the ramp's grade breaks the body misses the road's pitch by a good part of a degree
        assert np.max(np.abs(body - road)) > 0.3


def test_base_excitation_lags_overshoots_and_keeps_the_level() -> None:
    x = np.where(np.arange(2000) / RATE_HZ < 1.0, 0.0, 1.0)
    y = base_excitation(x, 1.2, 0.45, RATE_HZ)
    assert y[-1] == pytest.approx(1.0, abs=1e-3)
    assert 1.05 < y.max() < 1.5  # a damped mode overshoots a step of the road's pitch
    half = np.flatnonzero(y >= 0.5)[0] / RATE_HZ - 1.0
    assert 0.02 < half < 0.3


YAW_RAD = np.radians(10.0)  # the phone's forward axis 10 deg off the car's


@pytest.fixture(scope="module")
def one_trip():
    """A `situations` path and drive; the car with and without the base-excited pitch."""
    sc = get_scenario("situations")
    world = build_world(sc.world, np.random.default_rng(np.random.SeedSequence([1, 20190501])))
    path = build_trip_path(world, 1, sc.fleet, np.random.default_rng(4))
    motion = drive(path, DRIVERS[1], 20.0, np.random.default_rng(5))
    mount = MountModel(Rotation.from_euler("z", YAW_RAD), 0.0, 10.0, 0.25, 0.0, [])
    kins = {
        flag: simulate_kinematics(
            path, motion, VEHICLES[0], mount, np.random.default_rng(6), pitch_base_excitation=flag
        )
        for flag in (False, True)
    }
    return path, kins


def test_the_base_excited_body_misses_the_road_on_the_ramp_only(one_trip) -> None:
    path, kins = one_trip
    kin = kins[True]
    assert path.situation is not None
    i = np.clip(np.round(kin.s_m / 0.5).astype(int), 0, path.situation.size - 1)
    diff = kins[True].body_pitch_deg - kins[False].body_pitch_deg  # the same rng: same noise
    ramp = path.situation[i] == SITUATION_RAMP
    assert np.max(np.abs(diff[ramp])) > 0.3
    # on the loop's 45 m vertical curves at speed it is a few hundredths of a degree
    loop = np.isfinite(np.interp(kin.s_m, path.s_m, path.loop_s_m))
    assert np.percentile(np.abs(diff[loop]), 95) < 0.1


def test_a_misaligned_mount_couples_roll_into_pitch_in_the_hill_bottom_turn(one_trip) -> None:
    path, kins = one_trip
    kin = kins[False]
    yaw = YAW_RAD
    assert path.situation is not None
    i = np.clip(np.round(kin.s_m / 0.5).astype(int), 0, path.situation.size - 1)
    turn = (path.situation[i] == SITUATION_HILL_BOTTOM_TURN) & (kin.v_mps > 2.0)
    assert turn.sum() > 100
    a_lat = kin.v_mps**2 * np.interp(kin.s_m, path.s_m, path.curvature_1pm)
    assert np.max(np.abs(a_lat[turn])) > 1.5  # a tight turn: metres per second squared
    roll = np.radians(kin.body_roll_deg[turn])
    pitch = np.radians(kin.body_pitch_deg[turn])
    # the phone's forward axis: its pitch is cos(yaw) pitch + sin(yaw) roll (exactly below)
    phone_pitch = np.arcsin(kin.r_world_phone[turn][:, 2, 1])
    expected = np.arcsin(np.sin(yaw) * np.cos(pitch) * np.sin(roll) + np.cos(yaw) * np.sin(pitch))
    np.testing.assert_allclose(phone_pitch, expected, atol=np.radians(0.01))
    coupling_deg = np.degrees(phone_pitch - pitch)
    assert np.max(np.abs(coupling_deg)) > 0.2  # the roll of the turn shows as pitch
    # and the roll is the suspension's answer to the lateral acceleration (sign: leans out)
    assert np.corrcoef(kin.body_roll_deg[turn], a_lat[turn])[0, 1] < -0.5
