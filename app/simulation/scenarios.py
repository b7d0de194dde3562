"""Scenario definitions for the simulator.

Every number here is an error model or a world property; each is traced to the paper
(Gupta et al., Sec. 3.3, 4.2, 5.1) or to a cited public source in docs/simulator.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace


@dataclass(frozen=True)
class PhoneModel:
    """A class of phone IMU (datasheet figures of common phone MEMS parts).

    Noise densities are per sqrt(Hz); biases are the spread left after the phone's own factory
    calibration (uniform in +-value per axis).
    """

    name: str
    rate_hz: float
    acc_noise_ug_rthz: float  # accelerometer noise density, micro-g / sqrt(Hz)
    gyro_noise_dps_rthz: float  # gyroscope noise density, deg/s / sqrt(Hz)
    acc_bias_mps2: float  # residual accelerometer bias per axis
    acc_scale: float  # scale-factor error per axis (fraction)
    acc_cross_axis: float  # cross-axis sensitivity (fraction)
    gyro_turn_on_bias_dps: float  # turn-on bias per axis, estimated by the stationary calibration
    gyro_scale: float
    gyro_cross_axis: float
    gyro_g_sensitivity_dps_per_g: float  # bias change with linear acceleration
    mag_noise_ut: float = 0.4
    timestamp_jitter_s: float = 0.0005


# Datasheet-class figures: MPU-6500 (InvenSense PS-MPU-6500A rev 1.1: gyro 0.01 dps/rtHz,
# accel 300 ug/rtHz, gyro g-sensitivity 0.1 dps/g), BMI160 (Bosch BST-BMI160-DS000: gyro
# 0.007 dps/rtHz, accel 180 ug/rtHz), LSM6DSL (ST DocID028475: gyro 4 mdps/rtHz, accel 80 ug/rtHz).
PHONES: dict[str, PhoneModel] = {
    "mpu6500-class": PhoneModel(
        "mpu6500-class", 200.0, 300.0, 0.010, 0.10, 0.010, 0.010, 0.40, 0.008, 0.008, 0.10
    ),
    "bmi160-class": PhoneModel(
        "bmi160-class", 200.0, 180.0, 0.007, 0.08, 0.008, 0.008, 0.30, 0.006, 0.006, 0.08
    ),
    "lsm6dsl-class": PhoneModel(
        "lsm6dsl-class", 100.0, 80.0, 0.004, 0.06, 0.006, 0.005, 0.25, 0.005, 0.005, 0.05
    ),
}


@dataclass(frozen=True)
class VehicleModel:
    """Pitch/roll dynamics of a car body on its suspension (a damped 2nd-order mode)."""

    name: str
    wheelbase_m: float
    pitch_k_deg_per_mps2: float  # steady-state dive/squat per m/s^2 of longitudinal accel
    pitch_freq_hz: float
    pitch_damping: float
    roll_k_deg_per_mps2: float  # steady-state body roll per m/s^2 of lateral accel
    roll_freq_hz: float
    roll_damping: float
    vibration_mps2: float  # rms body vibration (engine + road), 8-40 Hz band
    tyre_scale_error: float  # OBD speed scale error (tyre wear and pressure)
    # squat per m/s^2 as a fraction of dive: suspension geometry (anti-dive, anti-squat) and the
    # driven axle make a car pitch less pulling away than braking
    squat_ratio: float = 1.0


# Sedans and a compact SUV; pitch gradients of 0.25-0.6 deg/(m/s^2) and 1.0-1.5 Hz pitch
# modes are typical of passenger cars (Gillespie, Fundamentals of Vehicle Dynamics, ch. 5-6;
# Sahlholm & Johansson 2010 cite the effect on grade estimation); squat 60-85 % of dive.
VEHICLES: tuple[VehicleModel, ...] = (
    VehicleModel("sedan-hybrid", 2.80, 0.42, 1.20, 0.45, 0.85, 1.5, 0.40, 0.18, 0.012, 0.70),
    VehicleModel("suv-compact", 2.64, 0.55, 1.05, 0.38, 1.10, 1.3, 0.35, 0.22, -0.008, 0.85),
    VehicleModel("sedan-midsize", 2.78, 0.38, 1.30, 0.50, 0.80, 1.6, 0.45, 0.15, 0.015, 0.60),
    VehicleModel("sedan-compact", 2.70, 0.33, 1.40, 0.48, 0.75, 1.7, 0.45, 0.20, -0.014, 0.65),
    VehicleModel("sedan-large", 2.77, 0.48, 1.10, 0.40, 0.95, 1.4, 0.38, 0.16, 0.005, 0.80),
)


@dataclass(frozen=True)
class DriverModel:
    """Intelligent Driver Model parameters (Treiber, Hennecke & Helbing 2000)."""

    name: str
    max_acc_mps2: float
    comfort_dec_mps2: float
    speed_factor: float  # desired speed / limit
    lateral_acc_mps2: float  # comfortable lateral acceleration in curves
    actuator_lag_s: float  # first-order lag of the realised acceleration (limits jerk)
    speed_wander: float  # relative std of the slowly varying desired speed


DRIVERS: tuple[DriverModel, ...] = (
    DriverModel("calm", 1.2, 1.6, 0.95, 1.8, 0.55, 0.03),
    DriverModel("normal", 1.5, 2.0, 1.00, 2.2, 0.45, 0.04),
    DriverModel("brisk", 1.9, 2.4, 1.05, 2.6, 0.40, 0.05),
    DriverModel("normal-2", 1.4, 1.9, 0.98, 2.0, 0.50, 0.04),
    DriverModel("calm-2", 1.1, 1.5, 0.93, 1.7, 0.60, 0.03),
)
AGGRESSIVE_DRIVERS: tuple[DriverModel, ...] = (
    DriverModel("aggressive", 2.6, 3.4, 1.12, 3.4, 0.28, 0.07),
    DriverModel("aggressive-2", 2.3, 3.0, 1.10, 3.0, 0.32, 0.06),
    DriverModel("brisk", 1.9, 2.4, 1.05, 2.6, 0.40, 0.05),
    DriverModel("aggressive-3", 2.8, 3.6, 1.15, 3.6, 0.25, 0.08),
    DriverModel("normal", 1.5, 2.0, 1.00, 2.2, 0.45, 0.04),
)


@dataclass(frozen=True)
class WorldConfig:
    """The road network and its terrain."""

    origin_lon_deg: float = -78.79
    origin_lat_deg: float = 42.99
    loop_length_m: float = 9000.0
    aspect: float = 1.6  # width / height of the loop's bounding rectangle
    terrain_relief_m: float = 18.0  # amplitude of the hills
    max_grade_deg: float = 5.0
    junction_spacing_m: tuple[float, float] = (350.0, 1100.0)
    with_bridge: bool = True
    with_underpass: bool = True
    n_side_roads: int = 8
    dem_crs: str = "EPSG:4326"
    dem_res_deg: float = 1.0 / 3600.0  # 1 arc-second posting (SRTM 1", ~30 m)
    dem_res_m: float = 30.0  # when the DEM is written in a projected CRS
    dem_corr_sigma_m: float = 2.0  # spatially correlated DEM error (SRTM: Rodriguez et al. 2006)
    dem_corr_length_m: float = 250.0
    dem_white_sigma_m: float = 0.6
    dem_quantum_m: float = 1.0  # SRTM heights are integer metres
    canopy_fraction: float = 0.10  # share of the area under trees/buildings seen by the radar
    canopy_height_m: tuple[float, float] = (3.0, 12.0)
    dem_void_fraction: float = 0.0


@dataclass(frozen=True)
class FleetConfig:
    n_trips: int = 15
    n_vehicles: int = 5
    phone_models: tuple[str, ...] = ("mpu6500-class", "bmi160-class", "lsm6dsl-class")
    with_obd: bool = True
    reverse_fraction: float = 0.33
    aggressive: bool = False
    loose_mount_trips: int = 0  # trips whose phone sits in a loose holder (a bad source)
    lot_slope_deg: float = 1.6  # std of the parking-lot grade and cross slope (Sec. 4.2)
    stationary_s: tuple[float, float] = (25.0, 35.0)  # the initial stop in the lot (Sec. 5.1)
    red_light_probability: float = 0.5
    congestion_events_per_km: float = 0.4
    gyro_drift_dps: float = 0.2  # within-trip bias drift bound (Sec. 3.3: "up to 0.2 deg/s")
    gyro_drift_tau_s: float = 180.0
    gps_sigma_m: tuple[float, float] = (2.0, 4.0)  # correlated GNSS error std per axis
    gps_tau_s: tuple[float, float] = (30.0, 90.0)
    gps_white_m: float = 0.8
    obd_rate_hz: float = 10.0
    obd_latency_s: tuple[float, float] = (0.15, 0.35)
    obd_clock_offset_s: float = 1.5  # max |offset| of the OBD time stamps from the phone clock
    trip_start_epoch_s: float = 1_557_000_000.0  # May 2019, as the paper's data collection
    laps: int = 1  # laps of the loop per trip
    # share of the phones (devices) with a barometer: most phones have one (issue 9); its
    # error model and the GNSS altitude's are in app/simulation/heights.py
    barometer_fraction: float = 0.75
    # situations where real drives show error (issue 9 item 5; off in the paper's scenarios):
    lot_loops: int = 0  # tight loops in the parking lot before leaving
    lot_loop_radius_m: tuple[float, float] = (15.0, 25.0)
    lot_loop_speed_mps: float = 4.0
    ramps: bool = False  # a short steep driveway/garage ramp with a reversal, leaving the lot
    ramp_length_m: tuple[float, float] = (10.0, 30.0)  # each of its up and down legs
    ramp_grade_deg: tuple[float, float] = (6.0, 12.0)
    ramp_speed_mps: float = 3.5
    hill_bottom_turn: bool = False  # the access road comes down a hill into the tight turn
    hill_grade_deg: tuple[float, float] = (5.0, 8.0)
    # body pitch follows the road's pitch through the suspension's pitch mode (base
    # excitation) instead of exactly: the body lags the road on short ramps
    pitch_base_excitation: bool = False


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    world: WorldConfig = field(default_factory=WorldConfig)
    fleet: FleetConfig = field(default_factory=FleetConfig)


_PAPER = Scenario(
    "paper",
    "The paper's setting: a ~9 km loop with a bridge and an underpass, 15 trips by 5 vehicles "
    "with 3 phone models, OBD-II speed.",
)

_HARD_WORLD = WorldConfig(
    terrain_relief_m=45.0,
    max_grade_deg=8.0,
    dem_crs="utm",
    canopy_fraction=0.16,
    dem_void_fraction=0.002,
)

SCENARIOS: dict[str, Scenario] = {
    "paper": _PAPER,
    "gps": replace(
        _PAPER,
        name="gps",
        description="The paper's world and fleet without OBD-II: speed from the phone's GNSS.",
        fleet=replace(_PAPER.fleet, with_obd=False),
    ),
    "hard": Scenario(
        "hard",
        "Steeper hills, aggressive drivers, one phone in a loose holder, DEM in UTM with voids.",
        world=_HARD_WORLD,
        fleet=FleetConfig(aggressive=True, loose_mount_trips=1, lot_slope_deg=2.2),
    ),
    "small": Scenario(
        "small",
        "A 2.5 km loop with 4 trips: for tests and quick looks.",
        world=WorldConfig(loop_length_m=2500.0, n_side_roads=4, junction_spacing_m=(300.0, 700.0)),
        fleet=FleetConfig(n_trips=4, n_vehicles=2, stationary_s=(20.0, 25.0)),
    ),
    "hour": Scenario(
        "hour",
        "The paper's world, one trip of five laps (over an hour of driving): the benchmark.",
        fleet=FleetConfig(n_trips=1, n_vehicles=1, laps=5, reverse_fraction=0.0),
    ),
    "crowd": Scenario(
        "crowd",
        "What a crowd gives: steep hills (relief 45 m, grades to 8 deg), no OBD-II, barometers "
        "in 80 % of the phones, 20 trips by 10 phones, one loose holder, DEM in UTM.",
        world=_HARD_WORLD,
        fleet=FleetConfig(
            n_trips=20,
            n_vehicles=10,
            with_obd=False,
            loose_mount_trips=1,
            barometer_fraction=0.8,
        ),
    ),
    "situations": Scenario(
        "situations",
        "Where real drives show error: a tight loop in the lot, a short steep ramp with a "
        "reversal, a tight turn at the bottom of a hill, body pitch excited by the road; on a "
        "small steep world, no OBD-II, barometers in 80 % of the phones.",
        world=replace(
            _HARD_WORLD, loop_length_m=2500.0, n_side_roads=4, junction_spacing_m=(300.0, 700.0)
        ),
        fleet=FleetConfig(
            n_trips=4,
            n_vehicles=2,
            stationary_s=(20.0, 25.0),
            with_obd=False,
            barometer_fraction=0.8,
            lot_loops=1,
            ramps=True,
            hill_bottom_turn=True,
            pitch_base_excitation=True,
        ),
    ),
    "demo": Scenario(
        "demo",
        "A 4 km loop with 8 trips by 4 vehicles: the service demo.",
        world=WorldConfig(loop_length_m=4000.0, n_side_roads=6),
        fleet=FleetConfig(n_trips=8, n_vehicles=4),
    ),
}


def get_scenario(name: str) -> Scenario:
    """The scenario called `name` (ValueError listing the known ones otherwise)."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}") from None
