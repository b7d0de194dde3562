"""Assemble a world and its fleet of trips; write them to disk in the contract's formats."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from scipy.spatial.transform import Rotation

from app.simulation.drive import build_trip_path, drive
from app.simulation.heights import (
    BarometerModel,
    GnssAltitudeModel,
    barometer,
    draw_barometer_phone,
    gnss_altitude,
)
from app.simulation.scenarios import (
    AGGRESSIVE_DRIVERS,
    DRIVERS,
    PHONES,
    VEHICLES,
    Scenario,
    get_scenario,
)
from app.simulation.sensors import gnss, obd, phone_imu
from app.simulation.truth import RoadTruth, Truth
from app.simulation.vehicle import MountModel, simulate_kinematics
from app.simulation.world import LOOP_STEP_M, World, build_world
from app.trips.model import SCHEMA
from app.trips.write import trip_to_bytes

SIM_RATE_HZ = 200.0
BAROMETER = BarometerModel()
GNSS_ALTITUDE = GnssAltitudeModel()
# the height sources draw from their own generators, seeded by (seed or trip seed, this), so
# that adding them left every other stream of a seed bit-identical
_HEIGHTS_STREAM = 31
# Earth's field near Buffalo NY (NOAA WMM 2019): declination -11 deg, inclination 68.5 deg, 52 uT
_DECL, _INCL, _F = np.radians(-11.0), np.radians(68.5), 52.0
EARTH_FIELD_UT = _F * np.array(
    [np.cos(_INCL) * np.sin(_DECL), np.cos(_INCL) * np.cos(_DECL), -np.sin(_INCL)]
)


@dataclass
class SimulatedTrip:
    """One simulated trip: its contract document and what really happened."""

    doc: dict[str, Any]
    meta: dict[str, Any]
    series: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def trip_id(self) -> str:
        return str(self.doc["trip_id"])


@dataclass
class SimulatedWorld:
    scenario: Scenario
    seed: int
    world: World
    roads_geojson: dict[str, Any]
    truth: Truth
    trips: list[SimulatedTrip] = field(default_factory=list)
    out_dir: Path | None = None


def _roads_geojson(world: World) -> dict[str, Any]:
    feats: list[dict[str, Any]] = []
    proj = world.projection
    for r in world.roads:
        v = r.xy_m[r.vertex_idx]
        lon, lat = proj.to_lonlat(v[:, 0], v[:, 1])
        feats.append(
            {
                "type": "Feature",
                "properties": {
                    "id": r.road_id,
                    "name": r.name,
                    "highway": r.highway,
                    "oneway": r.oneway != 0,
                },
                "geometry": {
                    "type": "LineString",
                    "coordinates": np.column_stack([lon, lat]).round(9).tolist(),
                },
            }
        )
    # shared junction vertices must be bit-identical: snap every vertex to the first occurrence
    seen: dict[tuple[float, float], list[float]] = {}
    for f in feats:
        coords = f["geometry"]["coordinates"]
        for i, c in enumerate(coords):
            key = (round(c[0], 7), round(c[1], 7))
            if key in seen:
                coords[i] = seen[key]
            else:
                seen[key] = c
    return {"type": "FeatureCollection", "features": feats}


def _truth(world: World, geo: dict[str, Any]) -> Truth:
    roads: dict[str, RoadTruth] = {}
    coords_by_id = {
        f["properties"]["id"]: np.asarray(f["geometry"]["coordinates"]) for f in geo["features"]
    }
    for r in world.roads:
        step = LOOP_STEP_M
        grid = np.arange(0.0, r.length_m + 1e-9, step)
        z = np.interp(grid, r.s_m, r.z_m)
        grade = np.degrees(np.arctan(np.gradient(z, step)))
        roads[r.road_id] = RoadTruth(
            r.road_id, step, grade, z, coords_by_id[r.road_id], r.s_m[r.vertex_idx]
        )
    loop = world.loop
    meta = {
        "loop_road_ids": world.loop_road_ids,
        "loop_length_m": loop.length_m,
        "bridge_loop_m": loop.bridge_m,
        "underpass_loop_m": loop.underpass_m,
        "junctions": [
            {"loop_s_m": j.s_m, "control": j.control, "corner": j.corner} for j in loop.junctions
        ],
    }
    return Truth(roads, meta)


def _mount(rng: np.random.Generator, base: Rotation, loose: bool, duration_s: float) -> MountModel:
    # the participant puts the phone back into the same holder: same orientation within a few deg
    jitter = Rotation.from_rotvec(rng.normal(0.0, np.radians(4.0), 3))
    rot = jitter * base
    if loose:
        slips = [
            (float(rng.uniform(0.2, 0.9) * duration_s), rng.normal(0.0, np.radians(1.2), 3))
            for _ in range(int(rng.integers(2, 4)))
        ]
        return MountModel(rot, float(rng.uniform(0.3, 0.5)), 4.0, 0.15, 3.0, slips)
    return MountModel(
        rot, float(rng.uniform(0.01, 0.05)), float(rng.uniform(8.0, 12.0)), 0.25, 1.0, []
    )


def _round(a: np.ndarray, decimals: int) -> np.ndarray:
    return np.round(np.asarray(a, float), decimals)


def _vector_stream(t_s: np.ndarray, xyz: np.ndarray, decimals: int) -> dict[str, np.ndarray]:
    """A three-axis stream of the trip format: time stamps to 0.1 ms, values to `decimals`."""
    return {"t": _round(t_s, 4), **{a: _round(xyz[:, k], decimals) for k, a in enumerate("xyz")}}


def generate(
    scenario: str | Scenario, seed: int, progress: Callable[[str], None] | None = None
) -> SimulatedWorld:
    """Build the world and simulate its fleet in memory."""
    sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
    rng = np.random.default_rng(np.random.SeedSequence([seed, 20190501]))
    world = build_world(sc.world, rng)
    geo = _roads_geojson(world)
    truth = _truth(world, geo)
    fleet = sc.fleet
    drivers = AGGRESSIVE_DRIVERS if fleet.aggressive else DRIVERS
    phone_names = fleet.phone_models
    n_veh = fleet.n_vehicles
    base_mounts = [
        Rotation.random(random_state=np.random.default_rng(rng.integers(1 << 31)))
        for _ in range(n_veh)
    ]
    hard_iron = [rng.normal(0.0, 25.0, 3) for _ in range(n_veh)]
    n_rev = round(fleet.reverse_fraction * fleet.n_trips)
    directions = np.array([1] * (fleet.n_trips - n_rev) + [-1] * n_rev)
    rng.shuffle(directions)
    # the loose holders are drawn apart from everything else, so that a fleet with a bad
    # source differs from the clean fleet only in that source's mount
    pick = np.random.default_rng(np.random.SeedSequence([seed, 77]))
    loose_trips = set(
        pick.choice(
            fleet.n_trips, size=min(fleet.loose_mount_trips, fleet.n_trips), replace=False
        ).tolist()
    )
    # which phones have a barometer, and what each one's is like
    heights_rng = np.random.default_rng(np.random.SeedSequence([seed, _HEIGHTS_STREAM]))
    n_baro = min(round(fleet.barometer_fraction * n_veh), n_veh)
    baro_devices = set(heights_rng.choice(n_veh, size=n_baro, replace=False).tolist())
    baro_phones = [draw_barometer_phone(BAROMETER, heights_rng) for _ in range(n_veh)]
    sim = SimulatedWorld(sc, seed, world, geo, truth)
    underpass_xy = None
    if world.loop.underpass_m is not None:
        underpass_xy = world.loop.xy_m[world.loop.at(np.array([world.loop.underpass_m]))[0]]
    for k in range(fleet.n_trips):
        if progress:
            progress(f"trip {k + 1}/{fleet.n_trips}")
        veh_i = k % n_veh
        vehicle = VEHICLES[veh_i % len(VEHICLES)]
        driver = drivers[veh_i % len(drivers)]
        phone = PHONES[phone_names[veh_i % len(phone_names)]]
        trip_seed = int(rng.integers(1 << 62))
        trip_rng = np.random.default_rng(trip_seed)
        path = build_trip_path(world, int(directions[k]), fleet, trip_rng)
        stationary = float(trip_rng.uniform(*fleet.stationary_s))
        motion = drive(path, driver, stationary, trip_rng, SIM_RATE_HZ)
        loose = k in loose_trips
        mount = _mount(
            np.random.default_rng(trip_seed + 1), base_mounts[veh_i], loose, float(motion.t_s[-1])
        )
        kin = simulate_kinematics(
            path,
            motion,
            vehicle,
            mount,
            trip_rng,
            SIM_RATE_HZ,
            pitch_base_excitation=fleet.pitch_base_excitation,
        )
        imu = phone_imu(
            kin,
            phone,
            fleet,
            trip_rng,
            SIM_RATE_HZ,
            EARTH_FIELD_UT,
            hard_iron[veh_i],
            mount.rotation.as_matrix(),
        )
        gps = gnss(kin, fleet, trip_rng, underpass_xy)
        trip_heights_rng = np.random.default_rng(
            np.random.SeedSequence([trip_seed, _HEIGHTS_STREAM])
        )
        alt = gnss_altitude(
            kin, gps.t_s, gps.latency_s, GNSS_ALTITUDE, trip_heights_rng, underpass_xy
        )
        lon, lat = world.projection.to_lonlat(gps.x_m, gps.y_m)
        t0 = fleet.trip_start_epoch_s + k * 3 * 3600.0 + float(trip_rng.uniform(0, 1800))
        digest = hashlib.sha256(f"{sc.name}:{seed}:{k}".encode()).hexdigest()
        trip_id = f"{sc.name}-s{seed}-t{k + 1:02d}-{digest[:8]}"
        streams: dict[str, Any] = {
            "accelerometer": _vector_stream(imu.t_s + t0, imu.acc, 4),
            "gyroscope": _vector_stream(imu.t_s + t0, imu.gyro, 6),
            "magnetometer": _vector_stream(imu.mag_t_s + t0, imu.mag, 2),
            "gps": {
                "t": _round(gps.t_s + t0, 3),
                "lat": _round(lat, 8),
                "lon": _round(lon, 8),
                "speed": _round(gps.speed_mps, 2),
                "bearing": [
                    None if not np.isfinite(b) else round(float(b), 1) for b in gps.bearing_deg
                ],
                "accuracy": _round(gps.accuracy_m, 1),
                "altitude": _round(alt.altitude_m, 2),
                "vertical_accuracy": _round(alt.vertical_accuracy_m, 1),
            },
        }
        baro = None
        if veh_i in baro_devices:
            baro = barometer(kin, BAROMETER, baro_phones[veh_i], trip_heights_rng, SIM_RATE_HZ)
            streams["barometer"] = {
                "t": _round(baro.t_s + t0, 4),
                "pressure": _round(baro.pressure_hpa, 4),
            }
        meta: dict[str, Any] = {
            "trip_id": trip_id,
            "vehicle": vehicle.name,
            "driver": driver.name,
            "phone_model": phone.name,
            "direction": int(directions[k]),
            "loose_mount": loose,
            "lot_grade_deg": path.lot_grade_deg,
            "lot_cross_deg": path.lot_cross_deg,
            "stationary_s": stationary,
            "pitch_k_deg_per_mps2": vehicle.pitch_k_deg_per_mps2 + mount.compliance_deg_per_mps2,
            "squat_k_deg_per_mps2": vehicle.pitch_k_deg_per_mps2 * vehicle.squat_ratio
            + mount.compliance_deg_per_mps2,
            "mount_rotvec": mount.rotation.as_rotvec().tolist(),
            "duration_s": float(motion.t_s[-1]),
            "distance_m": float(motion.s_m[-1]),
            "t0_epoch_s": t0,
            "gnss_altitude": alt.truth,
            "barometer": None if baro is None else baro.truth,
            "situations": path.situations or {},
        }
        if fleet.with_obd:
            ob = obd(kin, vehicle, fleet, trip_rng)
            streams["obd_speed"] = {"t": _round(ob.t_s + t0, 4), "speed": _round(ob.speed_mps, 4)}
            meta["obd_latency_s"] = ob.latency_s
            meta["obd_clock_offset_s"] = ob.clock_offset_s
        doc = {
            "schema": SCHEMA,
            "trip_id": trip_id,
            "device_id": f"phone-{veh_i + 1}",
            "vehicle_id": f"vehicle-{veh_i + 1}",
            "phone_model": phone.name,
            "streams": streams,
        }
        grade_path = np.degrees(np.arctan(np.gradient(path.z_m, path.s_m)))
        assert path.situation is not None
        path_i = np.clip(np.round(kin.s_m / LOOP_STEP_M).astype(int), 0, path.s_m.size - 1)
        situation = path.situation[path_i]
        series = {
            "t_s": kin.t_s + t0,
            "s_m": kin.s_m,
            "speed_mps": kin.v_mps,
            "accel_mps2": kin.a_long_mps2,
            "road_grade_deg": np.interp(kin.s_m, path.s_m, grade_path),
            "z_m": kin.z_m,
            "body_pitch_deg": kin.body_pitch_deg,
            "body_roll_deg": kin.body_roll_deg,
            "loop_s_m": np.interp(kin.s_m, path.s_m, path.loop_s_m),
            "road_pitch_deg": kin.road_pitch_deg,
            "yaw_rate_dps": np.degrees(np.gradient(kin.heading_rad, kin.t_s)),
            "situation": situation,
        }
        sim.trips.append(SimulatedTrip(doc, meta, series))
    sim.truth.meta["trips"] = [t.meta for t in sim.trips]
    return sim


def write_world(sim: SimulatedWorld, out_dir: str | Path) -> Path:
    """Write roads.geojson, dem.tif, trips/*.json.gz, truth.json and world.json."""
    from app.elevation import write_geotiff

    out = Path(out_dir)
    (out / "trips").mkdir(parents=True, exist_ok=True)
    (out / "roads.geojson").write_bytes(orjson.dumps(sim.roads_geojson))
    w = sim.world
    write_geotiff(out / "dem.tif", w.dem, w.dem_transform, w.dem_crs, nodata=-9999.0)
    for t in sim.trips:
        (out / "trips" / f"{t.trip_id}.json.gz").write_bytes(trip_to_bytes(t.doc, compress=True))
    (out / "truth.json").write_bytes(sim.truth.to_json_bytes())
    (out / "world.json").write_bytes(
        orjson.dumps(
            {
                "scenario": sim.scenario.name,
                "seed": sim.seed,
                "description": sim.scenario.description,
                "trips": len(sim.trips),
            }
        )
    )
    sim.out_dir = out
    return out


def simulate(
    scenario: str | Scenario,
    seed: int,
    out_dir: str | Path,
    progress: Callable[[str], None] | None = None,
) -> SimulatedWorld:
    """Generate a world and its fleet and write them to `out_dir`."""
    sim = generate(scenario, seed, progress)
    write_world(sim, out_dir)
    return sim
