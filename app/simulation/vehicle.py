"""Vehicle body and phone kinematics: what an ideal phone in the car would measure.

Frames: world ENU (x east, y north, z up); body (the paper's vehicle frame, Fig. 3):
x right, y forward, z up; phone: its own axes, fixed to the body by the mount rotation.
Body pitch = road pitch under the wheelbase + suspension dive/squat (a damped 2nd-order mode
driven by k * longitudinal acceleration) + roughness; body roll likewise from lateral
acceleration. The phone holder adds its own compliance and, when loose, slips.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal
from scipy.spatial.transform import Rotation

from app.simulation.drive import LANE_OFFSET_M, Motion, TripPath
from app.simulation.scenarios import VehicleModel
from app.trips.model import GRAVITY_MPS2


@dataclass
class MountModel:
    """How the phone sits in the car."""

    rotation: Rotation  # body_from_phone at rest
    compliance_deg_per_mps2: float  # holder pitch per m/s^2 of longitudinal acceleration
    freq_hz: float
    damping: float
    vibration_gain: float  # multiplies the body vibration reaching the phone
    slips: list[tuple[float, np.ndarray]]  # (time, rotation vector rad) permanent slips


@dataclass
class Kinematics:
    """Truth at the simulation rate (n samples)."""

    t_s: np.ndarray
    s_m: np.ndarray
    v_mps: np.ndarray
    a_long_mps2: np.ndarray
    xy_m: np.ndarray  # (n, 2) vehicle position (lane, not centre line)
    z_m: np.ndarray
    heading_rad: np.ndarray
    road_pitch_deg: np.ndarray  # grade under the wheelbase
    body_pitch_deg: np.ndarray
    body_roll_deg: np.ndarray
    f_phone: np.ndarray  # (n, 3) specific force in phone axes, m/s^2
    w_phone: np.ndarray  # (n, 3) angular rate in phone axes, rad/s
    a_lin_phone: np.ndarray  # (n, 3) kinematic acceleration in phone axes (for g-sensitivity)
    r_world_phone: np.ndarray  # (n, 3, 3)


def second_order(x: np.ndarray, freq_hz: float, damping: float, rate_hz: float) -> np.ndarray:
    """Unit-gain damped 2nd-order low-pass response (a suspension or holder mode)."""
    w = 2 * np.pi * freq_hz
    b, a = signal.bilinear([w * w], [1.0, 2 * damping * w, w * w], fs=rate_hz)
    return signal.lfilter(b, a, x)


def base_excitation(x: np.ndarray, freq_hz: float, damping: float, rate_hz: float) -> np.ndarray:
    """Response of a mass on a spring and damper to a moved base: (2 z w s + w^2) / (s^2 +
    2 z w s + w^2), started at rest on x[0]. The body on its suspension follows the road's
    pitch so: late and with an overshoot when the road's pitch changes within a period."""
    w = 2 * np.pi * freq_hz
    b, a = signal.bilinear([2 * damping * w, w * w], [1.0, 2 * damping * w, w * w], fs=rate_hz)
    zi = signal.lfilter_zi(b, a) * x[0]
    y, _ = signal.lfilter(b, a, x, zi=zi)
    return np.asarray(y)


def _band_noise(
    rng: np.random.Generator, n: int, lo_hz: float, hi_hz: float, rms: float, rate_hz: float
) -> np.ndarray:
    sos = signal.butter(
        2, [lo_hz, min(hi_hz, 0.45 * rate_hz)], btype="band", fs=rate_hz, output="sos"
    )
    x = signal.sosfilt(sos, rng.standard_normal(n + 2000))[2000:]
    return x / max(float(x.std()), 1e-12) * rms


def _interp_extrapolate(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """Linear interpolation that continues the end slopes (an axle beyond the path's ends)."""
    y = np.interp(x, xp, fp)
    lo = x < xp[0]
    hi = x > xp[-1]
    y[lo] = fp[0] + (x[lo] - xp[0]) * (fp[1] - fp[0]) / (xp[1] - xp[0])
    y[hi] = fp[-1] + (x[hi] - xp[-1]) * (fp[-1] - fp[-2]) / (xp[-1] - xp[-2])
    return y


def _axes(heading: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """world_from_body rotation matrices (n, 3, 3), columns = body x (right), y (fwd), z (up)."""
    sp, cp = np.sin(pitch), np.cos(pitch)
    sh, ch = np.sin(heading), np.cos(heading)
    sr, cr = np.sin(roll), np.cos(roll)
    fwd = np.stack([sh * cp, ch * cp, sp], axis=-1)
    r0 = np.stack([ch, -sh, np.zeros_like(ch)], axis=-1)
    u0 = np.stack([-sh * sp, -ch * sp, cp], axis=-1)
    right = r0 * cr[:, None] - u0 * sr[:, None]
    up = u0 * cr[:, None] + r0 * sr[:, None]
    return np.stack([right, fwd, up], axis=-1)


def body_rates(r_wb: np.ndarray, rate_hz: float) -> np.ndarray:
    """Angular velocity in the rotating frame, from R^T dR/dt (central differences)."""
    dr = np.gradient(r_wb, 1.0 / rate_hz, axis=0)
    omega = np.einsum("nji,njk->nik", r_wb, dr)  # R^T R'
    skew = 0.5 * (omega - np.transpose(omega, (0, 2, 1)))
    return np.stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]], axis=-1)


def simulate_kinematics(
    path: TripPath,
    motion: Motion,
    vehicle: VehicleModel,
    mount: MountModel,
    rng: np.random.Generator,
    rate_hz: float = 200.0,
    pitch_base_excitation: bool = False,
) -> Kinematics:
    """The car's and the phone's motion at `rate_hz` along `path` at the speeds of `motion`.

    With `pitch_base_excitation` the body follows the road's pitch under its wheelbase
    through its pitch mode (`base_excitation`) instead of exactly.
    """
    t, s, v, a = motion.t_s, motion.s_m, motion.v_mps, motion.a_mps2
    n = t.size
    ps = path.s_m
    heading = np.interp(s, ps, path.heading_rad)
    curv = np.interp(s, ps, path.curvature_1pm)
    z_c = np.interp(s, ps, path.z_m)
    half = 0.5 * vehicle.wheelbase_m
    z_front = _interp_extrapolate(s + half, ps, path.z_m)
    z_rear = _interp_extrapolate(s - half, ps, path.z_m)
    road_pitch = np.arctan2(z_front - z_rear, vehicle.wheelbase_m)
    # grade at the centre of gravity path, for the vertical acceleration
    slope = np.gradient(path.z_m, ps)
    theta_c = np.arctan(np.interp(s, ps, slope))
    dtheta_ds = np.interp(s, ps, np.gradient(np.arctan(slope), ps))
    road_roll = np.radians(np.interp(s, ps, path.roll_deg))
    a_lat = v * v * curv  # > 0 towards the right (centripetal in a right turn)

    # suspension modes (dive/squat and body roll) and road roughness
    speed_scale = np.clip(v / 15.0, 0.0, 1.5)
    # dive when braking, a smaller squat when pulling away
    a_pitch = np.where(a < 0.0, a, vehicle.squat_ratio * a)
    pitch_susp = np.radians(vehicle.pitch_k_deg_per_mps2) * second_order(
        a_pitch, vehicle.pitch_freq_hz, vehicle.pitch_damping, rate_hz
    )
    roll_susp = -np.radians(vehicle.roll_k_deg_per_mps2) * second_order(
        a_lat, vehicle.roll_freq_hz, vehicle.roll_damping, rate_hz
    )
    pitch_rough = np.radians(_band_noise(rng, n, 0.8, 4.0, 0.04, rate_hz)) * speed_scale
    roll_rough = np.radians(_band_noise(rng, n, 0.8, 5.0, 0.05, rate_hz)) * speed_scale
    body_road_pitch = road_pitch
    if pitch_base_excitation:
        body_road_pitch = base_excitation(
            road_pitch, vehicle.pitch_freq_hz, vehicle.pitch_damping, rate_hz
        )
    pitch = body_road_pitch + pitch_susp + pitch_rough
    roll = road_roll + roll_susp + roll_rough
    r_wb = _axes(heading, pitch, roll)

    # vehicle position in its lane and its acceleration in the world frame
    cx = np.interp(s, ps, path.xy_m[:, 0])
    cy = np.interp(s, ps, path.xy_m[:, 1])
    right_h = np.stack([np.cos(heading), -np.sin(heading)], axis=-1)
    xy = np.column_stack([cx, cy]) + LANE_OFFSET_M * right_h
    th = np.stack([np.sin(heading), np.cos(heading)], axis=-1)
    a_h_tan = a * np.cos(theta_c) - v * v * np.sin(theta_c) * dtheta_ds
    a_w = np.zeros((n, 3))
    a_w[:, :2] = a_h_tan[:, None] * th + (a_lat * np.cos(theta_c) ** 2)[:, None] * right_h
    a_w[:, 2] = a * np.sin(theta_c) + v * v * np.cos(theta_c) * dtheta_ds
    f_w = a_w + np.array([0.0, 0.0, GRAVITY_MPS2])

    # the phone in its holder: static rotation, compliance, slips
    r_bp0 = mount.rotation.as_matrix()
    holder = np.radians(mount.compliance_deg_per_mps2) * second_order(
        a, mount.freq_hz, mount.damping, rate_hz
    )
    holder = (
        holder
        + np.radians(_band_noise(rng, n, 3.0, 15.0, 0.02 * mount.vibration_gain, rate_hz))
        * speed_scale
    )
    rv = np.zeros((n, 3))
    rv[:, 0] = holder
    r_dyn = Rotation.from_rotvec(rv)
    if mount.slips:
        slip_total = np.zeros((n, 3))
        for t_slip, vec in mount.slips:
            ramp = np.clip((t - t_slip) / 0.3, 0.0, 1.0)
            slip_total += ramp[:, None] * vec[None, :]
        r_dyn = Rotation.from_rotvec(slip_total) * r_dyn
    r_bp = (r_dyn * Rotation.from_matrix(r_bp0)).as_matrix()  # body_from_phone(t)
    r_wp = np.einsum("nij,njk->nik", r_wb, r_bp)
    f_p = np.einsum("nji,nj->ni", r_wp, f_w)
    a_lin_p = np.einsum("nji,nj->ni", r_wp, a_w)
    w_p = body_rates(r_wp, rate_hz)
    # body vibration (engine, wheels) reaching the phone
    vib = vehicle.vibration_mps2 * mount.vibration_gain
    for k in range(3):
        f_p[:, k] += _band_noise(rng, n, 8.0, 40.0, vib, rate_hz) * (0.3 + speed_scale)
        w_p[:, k] += np.radians(
            _band_noise(rng, n, 6.0, 35.0, 0.25 * mount.vibration_gain, rate_hz)
        ) * (0.3 + speed_scale)
    return Kinematics(
        t_s=t,
        s_m=s,
        v_mps=v,
        a_long_mps2=a,
        xy_m=xy,
        z_m=z_c,
        heading_rad=heading,
        road_pitch_deg=np.degrees(road_pitch),
        body_pitch_deg=np.degrees(pitch),
        body_roll_deg=np.degrees(roll),
        f_phone=f_p,
        w_phone=w_p,
        a_lin_phone=a_lin_p,
        r_world_phone=r_wp,
    )
