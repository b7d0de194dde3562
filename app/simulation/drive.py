"""A trip's path through the world and its speed profile (Intelligent Driver Model).

The path is lot -> access road -> one lap of the loop (either direction) -> access road -> lot.
Stops come from the junctions' traffic control (lights red with a probability, stop signs),
congestion slow-downs and the parking at both ends; speed follows the limits and curvature.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from app.simulation.scenarios import DriverModel, FleetConfig
from app.simulation.world import CROWN_DEG, LOOP_STEP_M, World

LANE_OFFSET_M = 1.75  # cars drive in the right lane, not on the centre line

# per-sample situation codes of a trip (`TripPath.situation`, the trip's series["situation"])
SITUATION_NORMAL = 0
SITUATION_LOT_LOOP = 1  # a tight loop at low speed in the parking lot
SITUATION_RAMP = 2  # a short steep driveway/garage ramp with a reversal
SITUATION_HILL_BOTTOM_TURN = 3  # a tight turn (radius < 40 m) after coming down a hill
TIGHT_TURN_RADIUS_M = 40.0
HILL_DESCENT_M = 1.5  # came down at least this much over the 50 m before


@dataclass
class TripPath:
    """A trip's path sampled every LOOP_STEP_M. All arrays (n,) over `s_m` unless noted.

    `loop_s_m` is the loop distance (geometry direction) of each point, NaN off the loop;
    `direction` is +1/-1 on the loop (the lap's direction), 0 off it.
    """

    s_m: np.ndarray
    xy_m: np.ndarray  # (n, 2) centre line
    z_m: np.ndarray
    heading_rad: np.ndarray
    curvature_1pm: np.ndarray
    roll_deg: np.ndarray  # road cross slope seen by the car (> 0: right side down)
    speed_limit_mps: np.ndarray
    loop_s_m: np.ndarray
    direction: int
    stops: list[tuple[float, float]]  # (path distance, dwell seconds)
    lot_grade_deg: float
    lot_cross_deg: float
    situation: np.ndarray | None = None  # (n,) int8 SITUATION_* codes
    situations: dict[str, float] | None = None  # design values of the situations


def _grade_profile(
    s_m: np.ndarray, legs: list[tuple[float, float, float]], smooth_m: float
) -> np.ndarray:
    """Elevation (m, 0 at s_m[0]) of a road whose grade is `tan` over each leg (start, end,
    tan grade), 0 elsewhere; the grade's steps rounded over `smooth_m` (vertical curves)."""
    g = np.zeros(s_m.size)
    for a, b, tan_g in legs:
        g[(s_m >= a) & (s_m < b)] += tan_g
    g = ndimage.gaussian_filter1d(g, smooth_m / LOOP_STEP_M, mode="nearest")
    return np.concatenate(([0.0], np.cumsum(0.5 * (g[1:] + g[:-1]) * np.diff(s_m))))


def _lot_prefix(
    p0: np.ndarray,
    h0: np.ndarray,
    z0: float,
    lot_grade_deg: float,
    lot_cross_deg: float,
    fleet: FleetConfig,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, float]]:
    """The lot before the access road: loops on the lot's plane, then a straight ramp.

    Ends just before `p0` (the access road's start, heading `h0`, elevation `z0`). Returns xy
    (m, 2) , z (m,), roll (deg, m,), speed limit (m/s, m,), situation codes (m,) and the
    design values.
    """
    step = LOOP_STEP_M
    right0 = np.array([h0[1], -h0[0]])
    # the lot is a plane through the access road's start with the spot's grade and cross slope
    grad = np.tan(np.radians(lot_grade_deg)) * h0 - np.tan(np.radians(lot_cross_deg)) * right0
    design: dict[str, float] = {}
    ramp_len = 0.0
    legs: list[tuple[float, float, float]] = []
    if fleet.ramps:
        leg = float(rng.uniform(*fleet.ramp_length_m))
        sign = float(rng.choice([-1.0, 1.0]))
        tan_r = sign * np.tan(np.radians(rng.uniform(*fleet.ramp_grade_deg)))
        margin, top = 5.0, 3.0
        legs = [(margin, margin + leg, tan_r), (margin + leg + top, margin + 2 * leg + top, -tan_r)]
        ramp_len = 2 * margin + 2 * leg + top
        g_lot = float(grad @ h0)  # the legs are steeper or gentler by the lot's own grade
        design.update(
            ramp_grade_deg=float(np.degrees(np.arctan(tan_r))),
            ramp_first_leg_grade_deg=float(np.degrees(np.arctan(tan_r + g_lot))),
            ramp_second_leg_grade_deg=float(np.degrees(np.arctan(-tan_r + g_lot))),
            ramp_leg_m=leg,
            ramp_start_m=margin,
            ramp_top_m=top,
        )
    u = np.arange(0.0, ramp_len, step)  # the straight, ending a step before p0
    start = p0 - h0 * ramp_len
    xy_r = start + u[:, None] * h0
    z_r = z0 - (ramp_len - u) * float(grad @ h0)
    if legs:
        z_r = z_r + _grade_profile(u, legs, 1.0)
    sit_r = np.where(u > 0.0, SITUATION_RAMP, SITUATION_NORMAL).astype(np.int8) if legs else u * 0
    n_loops = max(int(fleet.lot_loops), 0)
    if n_loops:
        radius = float(rng.uniform(*fleet.lot_loop_radius_m))
        turn = float(rng.choice([-1.0, 1.0]))  # +1: to the right (clockwise)
        centre = start + turn * radius * right0
        n = round(2 * np.pi * radius * n_loops / step)
        phi = np.arange(n) / n * 2 * np.pi * n_loops
        # clockwise seen from above for a right turn: rotate (start - centre) by -turn * phi
        r0 = start - centre
        c, s_ = np.cos(-turn * phi), np.sin(-turn * phi)
        xy_c = centre + np.column_stack([c * r0[0] - s_ * r0[1], s_ * r0[0] + c * r0[1]])
        z_start = z_r[0] if u.size else z0
        z_c = z_start + (xy_c - start) @ grad
        design.update(lot_loop_radius_m=radius, lot_loop_turn=turn, lot_loops=float(n_loops))
    else:
        xy_c = np.zeros((0, 2))
        z_c = np.zeros(0)
    xy = np.vstack([xy_c, xy_r])
    z = np.concatenate([z_c, z_r])
    hd = np.gradient(xy, axis=0) if xy.shape[0] > 1 else np.tile(h0, (xy.shape[0], 1))
    hd = hd / np.maximum(np.hypot(hd[:, 0], hd[:, 1]), 1e-9)[:, None]
    right = np.column_stack([hd[:, 1], -hd[:, 0]])
    roll = np.degrees(-np.arctan(right @ grad))
    limit = np.concatenate(
        [np.full(xy_c.shape[0], fleet.lot_loop_speed_mps), np.full(u.size, fleet.ramp_speed_mps)]
    )
    sit = np.concatenate([np.full(xy_c.shape[0], SITUATION_LOT_LOOP), sit_r]).astype(np.int8)
    return xy, z, roll, limit, sit, design


def _hermite(z0: float, g0: float, z1: float, g1: float, s: np.ndarray) -> np.ndarray:
    L = s[-1]
    u = s / L
    h00 = 2 * u**3 - 3 * u**2 + 1
    h10 = u**3 - 2 * u**2 + u
    h01 = -2 * u**3 + 3 * u**2
    h11 = u**3 - u**2
    return h00 * z0 + h10 * L * g0 + h01 * z1 + h11 * L * g1


def build_trip_path(
    world: World, direction: int, fleet: FleetConfig, rng: np.random.Generator
) -> TripPath:
    loop = world.loop
    laps = max(int(fleet.laps), 1)
    n_loop = loop.s_m.size
    step = LOOP_STEP_M
    # loop lap in the chosen direction, starting and ending at junction 0 (loop s = 0)
    if direction > 0:
        idx = np.arange(0, laps * n_loop + 1) % n_loop
    else:
        idx = (-np.arange(0, laps * n_loop + 1)) % n_loop
    lap_xy = loop.xy_m[idx]
    lap_z = loop.z_m[idx]
    lap_loop_s = loop.s_m[idx].astype(float)
    lap_limit = loop.speed_limit_mps[idx]
    lap_super = (
        loop.superelevation[idx] * direction
    )  # tilt into right turns of the driven direction
    acc_xy = world.access_xy_m  # lot -> junction 0
    n_acc = acc_xy.shape[0]
    s_acc = np.arange(n_acc) * step
    # lot surfaces: a parking spot has its own grade and cross slope (Sec. 4.2's offset)
    lot_grade = float(rng.normal(0.0, fleet.lot_slope_deg))
    lot_cross = float(rng.normal(0.0, fleet.lot_slope_deg))
    end_grade = float(rng.normal(0.0, fleet.lot_slope_deg))
    g_loop0 = (lap_z[1] - lap_z[0]) / step
    g_loop1 = (lap_z[-1] - lap_z[-2]) / step
    z_in = _hermite(world.lot_z_m, np.tan(np.radians(lot_grade)), float(lap_z[0]), g_loop0, s_acc)
    z_out = _hermite(
        float(lap_z[-1]), g_loop1, world.lot_z_m, -np.tan(np.radians(end_grade)), s_acc
    )
    design: dict[str, float] = {}
    if fleet.hill_bottom_turn:
        # the access road comes down a hill into the turn onto the loop (and climbs it back)
        tan_h = np.tan(np.radians(rng.uniform(*fleet.hill_grade_deg)))
        end = float(s_acc[-1])
        hill = _grade_profile(s_acc, [(end - 55.0, end - 8.0, -tan_h)], 3.0)
        hill = hill - hill[-1]
        z_in = z_in + hill
        z_out = z_out + hill[::-1]
        design["hill_grade_deg"] = float(np.degrees(np.arctan(tan_h)))
    xy = np.vstack([acc_xy, lap_xy[1:], acc_xy[::-1][1:]])
    z = np.concatenate([z_in, lap_z[1:], z_out[1:]])
    loop_s = np.concatenate([np.full(n_acc, np.nan), lap_loop_s[1:], np.full(n_acc - 1, np.nan)])
    loop_s[n_acc - 1] = lap_loop_s[0]
    limit = np.concatenate([np.full(n_acc, 6.0), lap_limit[1:], np.full(n_acc - 1, 6.0)])
    end_cross = float(rng.normal(0.0, fleet.lot_slope_deg))
    roll_in = np.where(s_acc < 15.0, lot_cross, CROWN_DEG)
    roll_out = np.where(s_acc[::-1][1:] < 15.0, end_cross, CROWN_DEG)
    # on superelevated curves the lane's tilt into the curve replaces the crown
    lap_roll = np.where(np.abs(lap_super) > 0, np.degrees(np.arctan(lap_super)), CROWN_DEG)
    roll = np.concatenate([roll_in, lap_roll[1:], roll_out])
    n_pre = 0
    situation = np.zeros(xy.shape[0], dtype=np.int8)
    if fleet.lot_loops > 0 or fleet.ramps:
        h0 = (acc_xy[1] - acc_xy[0]) / np.hypot(*(acc_xy[1] - acc_xy[0]))
        pxy, pz, proll, plimit, psit, pdesign = _lot_prefix(
            acc_xy[0], h0, float(z[0]), lot_grade, lot_cross, fleet, rng
        )
        design.update(pdesign)
        n_pre = pxy.shape[0]
        xy = np.vstack([pxy, xy])
        z = np.concatenate([pz, z])
        loop_s = np.concatenate([np.full(n_pre, np.nan), loop_s])
        limit = np.concatenate([plimit, limit])
        situation = np.concatenate([psit, situation])
        # the lot's own cross slope: the roll is not smoothed across it as the crown is
        roll_pre = proll
    # superelevation runs off over tens of metres, never as a step
    roll = ndimage.gaussian_filter1d(roll, 12.0 / step, mode="nearest")
    if n_pre:
        roll = np.concatenate([roll_pre, roll])
    s = np.arange(xy.shape[0]) * step
    # the car cuts sharp corners a little: smooth the driven line, then derive heading/curvature
    xs = ndimage.gaussian_filter1d(xy[:, 0], 3.0 / step, mode="nearest")
    ys = ndimage.gaussian_filter1d(xy[:, 1], 3.0 / step, mode="nearest")
    dx, dy = np.gradient(xs), np.gradient(ys)
    heading = np.unwrap(np.arctan2(dx, dy))
    curv = np.gradient(heading) / np.maximum(np.hypot(dx, dy), 1e-9)
    curv = ndimage.gaussian_filter1d(curv, 2.0 / step, mode="nearest")
    xy_drive = np.column_stack([xs, ys])

    # stops: junctions (in the order the lap meets them), congestion, the parking at the end
    stops: list[tuple[float, float]] = []
    s_join = (n_pre + n_acc - 1) * step
    stops.append((s_join - 1.0, float(rng.uniform(1.0, 4.0))))  # yield before entering the loop
    lap_len = loop.length_m
    for lap in range(laps):
        for j in world.loop.junctions:
            if j.s_m < 1.0 and lap == 0:
                continue  # junction 0 is where the trip joins the loop
            d_lap = j.s_m if direction > 0 else (lap_len - j.s_m) % lap_len
            s_here = s_join + lap * lap_len + d_lap - 6.0  # stop lines are before junctions
            if j.control == "stop":
                stops.append((s_here, float(rng.uniform(0.8, 3.5))))
            elif j.control == "light" and rng.uniform() < fleet.red_light_probability:
                stops.append((s_here, float(rng.uniform(6.0, 40.0))))
    n_cong = rng.poisson(fleet.congestion_events_per_km * laps * lap_len / 1000.0)
    for _ in range(n_cong):
        s_c = s_join + rng.uniform(150.0, laps * lap_len - 150.0)
        stops.append((s_c, float(rng.uniform(0.5, 12.0))))
    s_lap_end = s_join + laps * lap_len
    stops.append((s_lap_end - 6.0, float(rng.uniform(1.0, 3.0))))  # turn back into the access road
    stops.append((float(s[-1]) - 1.0, 1e9))  # park
    stops.sort()
    # a tight turn after coming down a hill: where a misaligned mount couples roll into pitch
    z_before = np.interp(s - 50.0, s, z)
    hill_bottom = (np.abs(curv) > 1.0 / TIGHT_TURN_RADIUS_M) & (z_before - z >= HILL_DESCENT_M)
    situation[(situation == SITUATION_NORMAL) & hill_bottom] = SITUATION_HILL_BOTTOM_TURN
    return TripPath(
        s_m=s,
        xy_m=xy_drive,
        z_m=z,
        heading_rad=heading,
        curvature_1pm=curv,
        roll_deg=roll,
        speed_limit_mps=limit,
        loop_s_m=loop_s,
        direction=direction,
        stops=stops,
        lot_grade_deg=lot_grade,
        lot_cross_deg=lot_cross,
        situation=situation,
        situations=design,
    )


@dataclass
class Motion:
    """Longitudinal motion at the simulation rate: t (s), s (m along path), v (m/s), a (m/s^2)."""

    t_s: np.ndarray
    s_m: np.ndarray
    v_mps: np.ndarray
    a_mps2: np.ndarray


def _braking_envelope(v_lim: np.ndarray, step_m: float, dec: float) -> np.ndarray:
    """v(s) <= sqrt(v_lim(s')^2 + 2 dec (s' - s)) for all s' >= s (anticipate lower limits)."""
    v2 = v_lim**2
    out = v2.copy()
    for i in range(len(out) - 2, -1, -1):
        cand = out[i + 1] + 2 * dec * step_m
        if cand < out[i]:
            out[i] = cand
    return np.sqrt(out)


def drive(
    path: TripPath,
    driver: DriverModel,
    stationary_s: float,
    rng: np.random.Generator,
    rate_hz: float = 200.0,
    idm_rate_hz: float = 100.0,
) -> Motion:
    """Integrate the IDM along the path with stops and an actuator lag on acceleration."""
    step = LOOP_STEP_M
    # curve speed: comfortable lateral acceleration
    v_curve = np.sqrt(driver.lateral_acc_mps2 / np.maximum(np.abs(path.curvature_1pm), 1e-6))
    v_lim = np.minimum(path.speed_limit_mps * driver.speed_factor, v_curve)
    v_env = _braking_envelope(v_lim, step, 0.6 * driver.comfort_dec_mps2)
    dt = 1.0 / idm_rate_hz
    a_max, b = driver.max_acc_mps2, driver.comfort_dec_mps2
    s0, T = 2.0, 1.2
    stops = list(path.stops)
    s_end = float(path.s_m[-1])
    n_max = int((stationary_s + 4 * 3600) * idm_rate_hz)
    ts = np.empty(n_max)
    ss = np.empty(n_max)
    vs = np.empty(n_max)
    acs = np.empty(n_max)
    s = 0.0
    v = 0.0
    a = 0.0
    t = 0.0
    wander = 0.0
    k = 0
    dwell_left = -1.0
    stop_i = 0
    n_idle = int(stationary_s * idm_rate_hz)
    for _ in range(n_idle):
        ts[k], ss[k], vs[k], acs[k] = t, 0.0, 0.0, 0.0
        k += 1
        t += dt
    tau = driver.actuator_lag_s
    sq = 2.0 * np.sqrt(a_max * b)
    while k < n_max:
        i = min(int(s / step), v_env.size - 1)
        wander += (-wander / 60.0) * dt + driver.speed_wander * np.sqrt(
            2 * dt / 60.0
        ) * rng.standard_normal()
        v0 = max(float(v_env[i]) * (1.0 + wander), 0.5)
        a_cmd = a_max * (1.0 - (v / v0) ** 4)
        if stop_i < len(stops):
            s_stop, dwell = stops[stop_i]
            gap = s_stop - s
            if dwell_left >= 0.0:
                dwell_left -= dt
                a_cmd = min(a_cmd, -2.0) if v > 0 else 0.0
                if dwell_left < 0.0:
                    stop_i += 1
            elif gap < 250.0:
                s_star = s0 + v * T + v * v / sq
                a_cmd -= a_max * (s_star / max(gap + s0, 0.3)) ** 2
                if v < 0.15 and gap < 2.5:
                    dwell_left = dwell
                    a_cmd = 0.0
                    v = 0.0
        a_cmd = max(a_cmd, -7.0)
        a += (a_cmd - a) * min(dt / tau, 1.0)
        v_new = v + a * dt
        if v_new < 0.0:
            v_new = 0.0
            a = -v / dt if v > 0 else 0.0
        s += 0.5 * (v + v_new) * dt
        v = v_new
        ts[k], ss[k], vs[k], acs[k] = t, s, v, a
        k += 1
        t += dt
        if dwell_left >= 0.0 and stop_i == len(stops) - 1 and s >= s_end - 3.0:
            # parked: stay a few seconds, then the recording ends
            extra = int(rng.uniform(4.0, 8.0) * idm_rate_hz)
            for _ in range(extra):
                if k >= n_max:
                    break
                ts[k], ss[k], vs[k], acs[k] = t, s, 0.0, 0.0
                k += 1
                t += dt
            break
    ts, ss, vs, acs = ts[:k], ss[:k], vs[:k], acs[:k]
    # upsample: acceleration linearly; speed and distance re-integrated so all three agree
    t_out = np.arange(0.0, ts[-1], 1.0 / rate_hz)
    a_out = np.interp(t_out, ts, acs)
    v_out = np.interp(t_out, ts, vs)
    v_int = np.concatenate(([0.0], np.cumsum(0.5 * (a_out[1:] + a_out[:-1]) / rate_hz)))
    # keep the integral from drifting away from the IDM speed (numerical differences only)
    v_fix = v_out - v_int
    v_fix = ndimage.uniform_filter1d(v_fix, int(rate_hz))
    v_out = np.clip(v_int + v_fix, 0.0, None)
    a_out = np.gradient(v_out, 1.0 / rate_hz)
    a_out = ndimage.uniform_filter1d(a_out, 3)
    s_out = np.concatenate(([0.0], np.cumsum(0.5 * (v_out[1:] + v_out[:-1]) / rate_hz)))
    s_out = np.minimum(s_out, float(path.s_m[-1]))
    return Motion(t_out, s_out, v_out, a_out)
