"""Synthetic trips with a known answer, built from the simulator's physics with chosen errors."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from app.geodesy import LocalProjection
from app.simulation.drive import TripPath, drive
from app.simulation.fleet import EARTH_FIELD_UT
from app.simulation.scenarios import DRIVERS, PHONES, VEHICLES, FleetConfig
from app.simulation.sensors import gnss, obd, phone_imu
from app.simulation.vehicle import MountModel, simulate_kinematics
from app.simulation.world import CROWN_DEG
from app.trips.model import SCHEMA

PERFECT_PHONE = replace(
    PHONES["bmi160-class"],
    name="perfect",
    acc_noise_ug_rthz=0.0,
    gyro_noise_dps_rthz=0.0,
    acc_bias_mps2=0.0,
    acc_scale=0.0,
    acc_cross_axis=0.0,
    gyro_turn_on_bias_dps=0.0,
    gyro_scale=0.0,
    gyro_cross_axis=0.0,
    gyro_g_sensitivity_dps_per_g=0.0,
    timestamp_jitter_s=0.0,
)


def straight_path(
    grade_deg: float,
    length_m: float = 1600.0,
    stops_m: tuple[float, ...] = (600.0, 1100.0),
    reverse: bool = False,
) -> TripPath:
    """A straight road north: 25 m level (a parking spot) at both ends, 40 m transitions, a
    constant grade between; reversed, the same road driven south from its far end."""
    step = 0.5
    s = np.arange(0.0, length_m + step, step)
    g = np.tan(np.radians(grade_deg))
    up = np.clip((s - 25.0) / 40.0, 0.0, 1.0)
    down = np.clip((length_m - 25.0 - s) / 40.0, 0.0, 1.0)  # level again at the far end
    slope = g * (3 * up**2 - 2 * up**3) * (3 * down**2 - 2 * down**3)
    z = 100.0 + np.concatenate(([0.0], np.cumsum(0.5 * (slope[1:] + slope[:-1]) * step)))
    xy = np.column_stack([np.zeros_like(s), s])
    heading = np.zeros_like(s)
    stops = [(float(x), 4.0) for x in stops_m] + [(float(s[-1]) - 1.0, 1e9)]
    if reverse:
        # same road, driven the other way: the vehicle starts at the far end (where the road
        # is level too: the level stretch is mirrored)
        z = z[::-1].copy()
        xy = xy[::-1].copy()
        heading = np.full_like(s, np.pi)
    return TripPath(
        s_m=s,
        xy_m=xy,
        z_m=z,
        heading_rad=heading,
        curvature_1pm=np.zeros_like(s),
        roll_deg=np.where((s < 25.0) | (s > length_m - 25.0), 0.0, CROWN_DEG),  # level spots
        speed_limit_mps=np.full_like(s, 14.0),
        loop_s_m=s.copy(),
        direction=-1 if reverse else 1,
        stops=stops,
        lot_grade_deg=0.0,
        lot_cross_deg=0.0,
    )


def synthetic_doc(
    path: TripPath,
    mount: Rotation | None = None,
    seed: int = 0,
    phone=PERFECT_PHONE,
    with_obd: bool = True,
    vehicle=VEHICLES[0],
) -> tuple[dict, dict]:
    """A roadgrade.trip/v1 document for a drive along `path`, and its truth series."""
    rng = np.random.default_rng(seed)
    fleet = FleetConfig(gps_sigma_m=(1.0, 1.0), gps_white_m=0.3)
    motion = drive(path, DRIVERS[1], 20.0, rng)
    mount = mount if mount is not None else Rotation.from_euler("xyz", [80, 5, 30], degrees=True)
    mm = MountModel(mount, 0.0, 10.0, 0.3, 0.0, [])
    kin = simulate_kinematics(path, motion, vehicle, mm, rng)
    imu = phone_imu(kin, phone, fleet, rng, 200.0, EARTH_FIELD_UT, np.zeros(3), mount.as_matrix())
    g = gnss(kin, fleet, rng, None)
    proj = LocalProjection(7.0, 43.0)
    lon, lat = proj.to_lonlat(g.x_m, g.y_m)
    t0 = 1_700_000_000.0
    streams: dict = {
        "accelerometer": {
            "t": imu.t_s + t0,
            "x": imu.acc[:, 0],
            "y": imu.acc[:, 1],
            "z": imu.acc[:, 2],
        },
        "gyroscope": {
            "t": imu.t_s + t0,
            "x": imu.gyro[:, 0],
            "y": imu.gyro[:, 1],
            "z": imu.gyro[:, 2],
        },
        "gps": {
            "t": g.t_s + t0,
            "lat": lat,
            "lon": lon,
            "speed": g.speed_mps,
            "accuracy": g.accuracy_m,
        },
    }
    if with_obd:
        ob = obd(kin, vehicle, replace(fleet, obd_clock_offset_s=0.0), rng)
        streams["obd_speed"] = {"t": ob.t_s + t0, "speed": ob.speed_mps}
    doc = {
        "schema": SCHEMA,
        "trip_id": f"synthetic-{seed}",
        "device_id": "synthetic",
        "streams": streams,
    }
    grade = np.degrees(np.arctan(np.gradient(path.z_m, path.s_m)))
    truth = {
        "t_s": kin.t_s + t0,
        "s_m": kin.s_m,
        "road_grade_deg": np.interp(kin.s_m, path.s_m, grade),
        "accel_mps2": kin.a_long_mps2,
    }
    return doc, truth
