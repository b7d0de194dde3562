"""The simulated world: a road loop with junctions, side roads, a bridge and an underpass,
the terrain it runs over, the true road surface, and a 30 m DEM with realistic errors.

Coordinates: a local transverse-Mercator plane (x east, y north, metres) centred on the
scenario's origin (`app.geodesy.LocalProjection`). The loop is sampled finely (`LOOP_STEP_M`)
for the vehicle simulation and the truth; the road file carries a simplified polyline that
keeps every junction vertex, so that segment geometry and truth agree to millimetres.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyproj
import shapely
from scipy import ndimage

from app.geodesy import METRES_PER_DEGREE_EQUATOR, LocalProjection
from app.simulation.scenarios import WorldConfig

LOOP_STEP_M = 0.5
CROWN_DEG = float(np.degrees(np.arctan(0.02)))  # 2 % lane cross slope, down to the right


@dataclass
class Junction:
    """A node of the loop where a side road meets it, with its traffic control."""

    s_m: float
    control: str  # "light", "stop" or "none"
    corner: bool


@dataclass
class Road:
    """A road of the world: polyline in the local plane and its true surface.

    `s_m` is the fine distance along the road; `z_m`, `grade_deg` are the truth at `s_m`.
    `vertex_idx` are indices into the fine arrays of the vertices written to roads.geojson.
    """

    road_id: str
    name: str
    highway: str
    xy_m: np.ndarray
    s_m: np.ndarray
    z_m: np.ndarray
    vertex_idx: np.ndarray
    oneway: int = 0

    @property
    def grade_deg(self) -> np.ndarray:
        return np.degrees(np.arctan(np.gradient(self.z_m, self.s_m)))

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])


@dataclass
class Loop:
    """The driven loop, finely sampled. All arrays are (n,) over `s_m` (closed: s wraps)."""

    s_m: np.ndarray
    xy_m: np.ndarray
    z_m: np.ndarray
    heading_rad: np.ndarray  # clockwise from north
    curvature_1pm: np.ndarray  # signed, > 0 turning right when driven forward
    speed_limit_mps: np.ndarray
    superelevation: np.ndarray  # signed tangent of the road's tilt into right turns
    road_index: np.ndarray  # which loop road each point belongs to
    junctions: list[Junction]
    bridge_m: tuple[float, float] | None
    underpass_m: float | None
    length_m: float

    def at(self, s_m: np.ndarray) -> np.ndarray:
        """Indices of the fine samples nearest to loop distances `s_m` (wrapped)."""
        s = np.mod(s_m, self.length_m)
        return np.clip(np.rint(s / LOOP_STEP_M).astype(np.int64), 0, self.s_m.size - 1)


@dataclass
class World:
    config: WorldConfig
    projection: LocalProjection
    loop: Loop
    roads: list[Road]
    loop_road_ids: list[str]
    access_xy_m: np.ndarray  # parking lot -> loop start, fine path
    access_z_m: np.ndarray
    lot_xy_m: np.ndarray
    lot_z_m: float
    dem: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 0)))
    dem_transform: Any = None
    dem_crs: str = "EPSG:4326"
    terrain_params: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------------------------
# Terrain


class Terrain:
    """Smooth random hills plus the bridge's valley: T(x, y) in metres."""

    def __init__(
        self, rng: np.random.Generator, bbox: tuple[float, float, float, float], relief_m: float
    ) -> None:
        x0, y0, x1, y1 = bbox
        n = 14
        self.cx = rng.uniform(x0 - 500, x1 + 500, n)
        self.cy = rng.uniform(y0 - 500, y1 + 500, n)
        self.r = rng.uniform(350.0, 1100.0, n)
        self.h = rng.normal(0.0, relief_m, n)
        # a long, gentle regional tilt (the terrain is never flat)
        ang = rng.uniform(0, 2 * np.pi)
        tilt = rng.uniform(0.002, 0.008)
        self.tx, self.ty = tilt * np.cos(ang), tilt * np.sin(ang)
        self.base_m = 180.0 + rng.uniform(0, 60)
        self.valley: tuple[float, float, float, float, float] | None = (
            None  # x, y, nx, ny, depth, width
        )

    def set_valley(
        self, x: float, y: float, axis_dx: float, axis_dy: float, depth_m: float, width_m: float
    ) -> None:
        self.valley = (x, y, axis_dx, axis_dy, depth_m, width_m)  # type: ignore[assignment]

    def height(self, x: np.ndarray, y: np.ndarray, with_valley: bool = True) -> np.ndarray:
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        z = self.base_m + self.tx * x + self.ty * y
        for cx, cy, r, h in zip(self.cx, self.cy, self.r, self.h, strict=True):
            z = z + h * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * r * r))
        if with_valley and self.valley is not None:
            vx, vy, ax, ay, depth, width = self.valley  # type: ignore[misc]
            # distance from the valley's axis line (through (vx, vy) along (ax, ay))
            d = np.abs((x - vx) * ay - (y - vy) * ax)
            z = z - depth * np.exp(-0.5 * (d / width) ** 2)
        return z


# --------------------------------------------------------------------------------------------
# Geometry helpers


def _fillet_path(
    pts: np.ndarray, radii: np.ndarray, step_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Closed polyline through control points with circular fillets of the given radii.

    Returns the finely sampled path (n, 2) and, for every control point, the index of the
    sample at the middle of its arc.
    """
    n = len(pts)
    pieces: list[np.ndarray] = []
    mids: list[int] = []
    # tangent points for each corner
    starts, ends, arcs = [], [], []
    for i in range(n):
        p_prev, p, p_next = pts[i - 1], pts[i], pts[(i + 1) % n]
        d1 = (p - p_prev) / np.linalg.norm(p - p_prev)
        d2 = (p_next - p) / np.linalg.norm(p_next - p)
        turn = np.arctan2(d1[0] * d2[1] - d1[1] * d2[0], d1 @ d2)
        r = radii[i]
        tl = r * np.tan(abs(turn) / 2)
        limit = 0.45 * min(np.linalg.norm(p - p_prev), np.linalg.norm(p_next - p))
        if tl > limit:
            tl = limit
            r = tl / max(np.tan(abs(turn) / 2), 1e-9)
        a = p - d1 * tl
        b = p + d2 * tl
        starts.append(a)
        ends.append(b)
        arcs.append((a, b, d1, turn, r))
    total: list[np.ndarray] = []
    count = 0
    for i in range(n):
        a, b, d1, turn, r = arcs[i]
        # arc from a to b
        if abs(turn) < 1e-6:
            arc = np.array([a, b])
        else:
            normal = np.array([-d1[1], d1[0]]) * np.sign(turn)
            centre = a + normal * r
            a0 = np.arctan2(a[1] - centre[1], a[0] - centre[0])
            n_arc = max(int(np.ceil(abs(turn) * r / step_m)), 2)
            ang = a0 + np.linspace(0.0, turn, n_arc + 1)
            arc = np.column_stack([centre[0] + r * np.cos(ang), centre[1] + r * np.sin(ang)])
        # straight from b to next a
        nxt = arcs[(i + 1) % n][0]
        length = np.linalg.norm(nxt - b)
        n_str = max(int(np.ceil(length / step_m)), 1)
        straight = b + (nxt - b) * np.linspace(0.0, 1.0, n_str + 1)[:, None]
        mids.append(count + len(arc) // 2)
        piece = np.vstack([arc, straight[1:]])
        total.append(piece)
        count += len(piece)
    path = np.vstack(total)
    del pieces, starts, ends
    return path, np.array(mids)


def _resample(path: np.ndarray, step_m: float, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """Resample a polyline at a uniform arc-length step. Returns (xy, s)."""
    p = np.vstack([path, path[:1]]) if closed else path
    seg = np.hypot(*np.diff(p, axis=0).T)
    s = np.concatenate(([0.0], np.cumsum(seg)))
    total = s[-1]
    n = int(np.floor(total / step_m))
    s_new = np.arange(n + (0 if closed else 1)) * step_m
    if not closed and s_new[-1] < total - 1e-9:
        s_new = np.append(s_new, total)
    xy = np.column_stack([np.interp(s_new, s, p[:, 0]), np.interp(s_new, s, p[:, 1])])
    return xy, s_new


def _heading_curvature(xy: np.ndarray, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    mode = "wrap" if closed else "nearest"
    dx = ndimage.gaussian_filter1d(np.gradient(xy[:, 0]), 4, mode=mode)
    dy = ndimage.gaussian_filter1d(np.gradient(xy[:, 1]), 4, mode=mode)
    heading = np.arctan2(dx, dy)  # clockwise from north
    dh = np.angle(np.exp(1j * np.diff(np.unwrap(heading))))
    ds = np.hypot(dx, dy)
    curv = np.concatenate((dh, dh[-1:])) / np.maximum(ds, 1e-9)
    curv = ndimage.gaussian_filter1d(curv, 6, mode=mode)
    return heading, curv


def _smooth_profile(z: np.ndarray, sigma_m: float, step_m: float, closed: bool) -> np.ndarray:
    return ndimage.gaussian_filter1d(z, sigma_m / step_m, mode="wrap" if closed else "nearest")


def _limit_grade(z: np.ndarray, s_step: float, max_grade_deg: float, closed: bool) -> np.ndarray:
    """Flatten the profile around its mean until no grade exceeds the design limit."""
    limit = np.tan(np.radians(max_grade_deg))
    for _ in range(60):
        g = np.abs(np.gradient(z, s_step))
        if g.max() <= limit:
            break
        mean = z.mean()
        z = mean + (z - mean) * min(0.97, limit / g.max() * 1.02)
        z = _smooth_profile(z, 5.0, s_step, closed)
    return z


# --------------------------------------------------------------------------------------------
# World construction


_LOOP_NAMES = ("Maple Street", "Niagara Parkway", "Skyway Expressway", "Elmwood Avenue")
_LOOP_CLASSES = (("secondary", 13.9), ("primary", 19.4), ("trunk", 25.0), ("secondary", 13.9))


def build_world(cfg: WorldConfig, rng: np.random.Generator) -> World:
    """Generate the world for one seed (geometry, truth surface, DEM)."""
    proj = LocalProjection(cfg.origin_lon_deg, cfg.origin_lat_deg)
    height = cfg.loop_length_m / (2 * (1 + cfg.aspect))
    width = cfg.aspect * height
    corners = np.array([[0.0, 0.0], [0.0, height], [width, height], [width, 0.0]])
    corners -= corners.mean(axis=0)
    # clockwise when seen from above (north up): up the west side, east along the north side...
    ctrl: list[np.ndarray] = []
    radii: list[float] = []
    corner_flags: list[bool] = []
    side_of_ctrl: list[int] = []
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        ctrl.append(a)
        radii.append(rng.uniform(16.0, 24.0))
        corner_flags.append(True)
        side_of_ctrl.append(i)
        # gentle bends along the side
        side_len = np.linalg.norm(b - a)
        d = (b - a) / side_len
        nrm = np.array([d[1], -d[0]])
        n_bends = int(rng.integers(1, 3))
        for f in np.sort(rng.uniform(0.25, 0.75, n_bends)):
            ctrl.append(a + d * side_len * f + nrm * rng.uniform(-45.0, 45.0))
            radii.append(rng.uniform(250.0, 500.0) if i != 2 else rng.uniform(400.0, 800.0))
            corner_flags.append(False)
            side_of_ctrl.append(i)
    pts = np.array(ctrl)
    path, mids = _fillet_path(pts, np.array(radii), 0.25)
    # exact loop start at the middle of the first corner's arc: the first junction
    path = np.roll(path, -mids[0], axis=0)
    mids = (mids - mids[0]) % len(path)
    xy, s = _resample(path, LOOP_STEP_M, closed=True)
    # map control-point arc middles to the resampled path
    seg = np.hypot(*np.diff(np.vstack([path, path[:1]]), axis=0).T)
    s_path = np.concatenate(([0.0], np.cumsum(seg)))
    s_mid = s_path[mids]
    length = float(s_path[-1])
    n = xy.shape[0]
    length = n * LOOP_STEP_M  # closed sampled length
    heading, curv = _heading_curvature(xy, closed=True)

    corner_s = [float(s_mid[i]) for i in range(len(ctrl)) if corner_flags[i]]
    corner_s_arr = np.array(corner_s)
    # loop roads: one per side, from corner to corner
    road_index = np.zeros(n, dtype=np.int64)
    for k in range(4):
        lo = corner_s_arr[k]
        hi = corner_s_arr[(k + 1) % 4] if k < 3 else length
        road_index[(s >= lo) & (s < hi)] = k

    x0, y0 = xy.min(axis=0) - 600
    x1, y1 = xy.max(axis=0) + 600
    terrain = Terrain(rng, (x0, y0, x1, y1), cfg.terrain_relief_m)

    # --- bridge over a valley on side 1, underpass on side 3
    def side_range(k: int) -> tuple[float, float]:
        lo = corner_s_arr[k]
        hi = corner_s_arr[k + 1] if k < 3 else length
        return float(lo), float(hi)

    bridge: tuple[float, float] | None = None
    if cfg.with_bridge:
        lo, hi = side_range(1)
        sb = rng.uniform(lo + 0.35 * (hi - lo), lo + 0.65 * (hi - lo))
        ib = int(sb / LOOP_STEP_M)
        hd = heading[ib]
        depth = rng.uniform(11.0, 16.0)
        width_v = rng.uniform(55.0, 80.0)
        # valley axis perpendicular to the road
        terrain.set_valley(xy[ib, 0], xy[ib, 1], np.cos(hd), -np.sin(hd), depth, width_v)
        half = width_v * np.sqrt(2 * np.log(depth / 0.4))
        bridge = (sb - half, sb + half)
    underpass: float | None = None
    if cfg.with_underpass:
        lo, hi = side_range(3)
        underpass = float(rng.uniform(lo + 0.3 * (hi - lo), lo + 0.7 * (hi - lo)))

    # --- the true road surface of the loop
    z_terrain = terrain.height(xy[:, 0], xy[:, 1])
    z_raw = z_terrain.copy()
    if bridge is not None:
        in_b = (s >= bridge[0]) & (s <= bridge[1])
        z_raw[in_b] = terrain.height(xy[in_b, 0], xy[in_b, 1], with_valley=False)
    z = _smooth_profile(z_raw, 45.0, LOOP_STEP_M, closed=True)  # vertical curves
    if bridge is not None:
        # the deck is a straight line with a gentle crest between its abutments
        in_b = (s >= bridge[0]) & (s <= bridge[1])
        i0, i1 = np.flatnonzero(in_b)[[0, -1]]
        u = (s[in_b] - s[i0]) / (s[i1] - s[i0])
        crest = rng.uniform(0.4, 1.0) * 4 * u * (1 - u)
        z[in_b] = z[i0] + (z[i1] - z[i0]) * u + crest
        z = _smooth_profile(z, 12.0, LOOP_STEP_M, closed=True)
    if underpass is not None:
        d = np.angle(np.exp(1j * 2 * np.pi * (s - underpass) / length)) * length / (2 * np.pi)
        z = z - rng.uniform(1.0, 2.0) * np.exp(-0.5 * (d / 35.0) ** 2)
    z = _limit_grade(z, LOOP_STEP_M, cfg.max_grade_deg, closed=True)

    # speed limits and superelevation
    limit = np.array([_LOOP_CLASSES[k][1] for k in range(4)])[road_index]
    radius = 1.0 / np.maximum(np.abs(curv), 1e-6)
    superelev = np.where(
        radius < 1200.0, np.sign(curv) * np.minimum(0.06, limit**2 / (9.81 * radius) * 0.5), 0.0
    )

    # --- junctions: the corners plus T-junctions along the non-expressway sides
    junctions: list[Junction] = [
        Junction(cs, str(rng.choice(["light", "stop", "light"])), True) for cs in corner_s
    ]
    lo_sp, hi_sp = cfg.junction_spacing_m
    keep_out: list[tuple[float, float]] = []
    if bridge is not None:
        keep_out.append((bridge[0] - 60, bridge[1] + 60))
    if underpass is not None:
        keep_out.append((underpass - 80, underpass + 80))
    n_side = 0
    for k in (0, 1, 3):
        a, b = side_range(k)
        pos = a + rng.uniform(lo_sp, hi_sp)
        while pos < b - 250 and n_side < cfg.n_side_roads:
            i = int(pos / LOOP_STEP_M)
            straight = radius[i] > 150.0
            if straight and all(not (o0 <= pos <= o1) for o0, o1 in keep_out):
                ctrl_type = str(rng.choice(["none", "none", "stop", "light"]))
                junctions.append(Junction(float(pos), ctrl_type, False))
                n_side += 1
            pos += rng.uniform(lo_sp, hi_sp)
    junctions.sort(key=lambda j: j.s_m)

    loop = Loop(
        s_m=s,
        xy_m=xy,
        z_m=z,
        heading_rad=heading,
        curvature_1pm=curv,
        speed_limit_mps=limit,
        superelevation=superelev,
        road_index=road_index,
        junctions=junctions,
        bridge_m=bridge,
        underpass_m=underpass,
        length_m=length,
    )

    roads = _loop_roads(loop, corner_s_arr)
    loop_ids = [r.road_id for r in roads]
    roads += _side_roads(loop, terrain, rng)
    overpass = _overpass(loop, terrain, rng) if underpass is not None else None
    if overpass is not None:
        roads.append(overpass)

    # --- the parking lot and its access road (not part of the road network)
    i_start = 0
    hd0 = heading[i_start]
    outward = np.array([np.sin(hd0 - np.pi / 2), np.cos(hd0 - np.pi / 2)])
    # the access road leaves the first junction perpendicular to the loop, into its inside
    centre = xy.mean(axis=0)
    if outward @ (xy[i_start] - centre) > 0:
        outward = -outward
    lot_xy = xy[i_start] + outward * 90.0
    acc_path = np.array([lot_xy, xy[i_start]])
    acc_xy, acc_s = _resample(acc_path, LOOP_STEP_M, closed=False)
    lot_z = float(terrain.height(lot_xy[0:1], lot_xy[1:2])[0])
    acc_z = lot_z + (z[i_start] - lot_z) * (0.5 - 0.5 * np.cos(np.pi * acc_s / acc_s[-1]))

    world = World(
        config=cfg,
        projection=proj,
        loop=loop,
        roads=roads,
        loop_road_ids=loop_ids,
        access_xy_m=acc_xy,
        access_z_m=acc_z,
        lot_xy_m=lot_xy,
        lot_z_m=lot_z,
    )
    _build_dem(world, terrain, overpass, rng)
    return world


def _simplify_keep(xy: np.ndarray, keep: np.ndarray, tol_m: float) -> np.ndarray:
    """Vertex indices of a simplified polyline that always keeps the `keep` indices."""
    keep = np.unique(np.concatenate(([0, len(xy) - 1], keep)))
    out: list[int] = []
    for a, b in itertools.pairwise(keep):
        piece = xy[a : b + 1]
        simp = shapely.simplify(shapely.LineString(piece), tol_m, preserve_topology=False)
        coords = np.asarray(simp.coords)
        # map simplified coords back to indices of the piece
        idx = []
        j = 0
        for c in coords:
            while j < len(piece) and not np.allclose(piece[j], c, atol=1e-9):
                j += 1
            idx.append(a + min(j, len(piece) - 1))
        out.extend(idx[:-1])
    out.append(int(keep[-1]))
    return np.array(sorted(set(out)), dtype=np.int64)


def _loop_roads(loop: Loop, corner_s: np.ndarray) -> list[Road]:
    roads: list[Road] = []
    n = loop.s_m.size
    junction_idx = np.array([round(j.s_m / LOOP_STEP_M) % n for j in loop.junctions])
    for k in range(4):
        i0 = round(corner_s[k] / LOOP_STEP_M)
        i1 = round(corner_s[k + 1] / LOOP_STEP_M) if k < 3 else n  # wraps to index 0
        idx = np.arange(i0, i1 + 1)
        idx_mod = idx % n
        xy = loop.xy_m[idx_mod]
        z = loop.z_m[idx_mod]
        s = (idx - i0) * LOOP_STEP_M
        inner = [int(j - i0) for j in junction_idx if i0 < j < i1]
        vidx = _simplify_keep(xy, np.array(inner, dtype=np.int64), 0.02)
        roads.append(Road(f"r{k + 1}", _LOOP_NAMES[k], _LOOP_CLASSES[k][0], xy, s, z, vidx))
    return roads


def _side_roads(loop: Loop, terrain: Terrain, rng: np.random.Generator) -> list[Road]:
    roads: list[Road] = []
    centre = loop.xy_m.mean(axis=0)
    for k, j in enumerate(loop.junctions):
        i = round(j.s_m / LOOP_STEP_M) % loop.s_m.size
        p = loop.xy_m[i]
        hd = loop.heading_rad[i]
        if j.corner:
            # a corner junction: the side road leaves outwards (the parking lot's access road
            # leaves the first corner inwards, so the two never overlap)
            direction = np.array([np.sin(hd + np.pi / 2), np.cos(hd + np.pi / 2)])
            direction = direction if direction @ (p - centre) > 0 else -direction
        else:
            direction = np.array([np.sin(hd + np.pi / 2), np.cos(hd + np.pi / 2)])
            if rng.uniform() < 0.5:
                direction = -direction
        length = rng.uniform(180.0, 320.0)
        bend = rng.uniform(-0.25, 0.25)
        t = np.linspace(0.0, 1.0, 60)
        ang = np.arctan2(direction[1], direction[0]) + bend * t
        steps = np.column_stack([np.cos(ang), np.sin(ang)]) * (length / (len(t) - 1))
        pts = p + np.vstack([[0, 0], np.cumsum(steps[:-1], axis=0)])
        xy, s = _resample(pts, LOOP_STEP_M, closed=False)
        xy[0] = p
        zt = terrain.height(xy[:, 0], xy[:, 1])
        z = _smooth_profile(zt, 30.0, LOOP_STEP_M, closed=False)
        z = z + (loop.z_m[i] - z[0]) * np.exp(-s / 60.0)  # meets the loop's surface
        vidx = _simplify_keep(xy, np.zeros(0, dtype=np.int64), 0.02)
        roads.append(Road(f"s{k + 1}", f"Side Road {k + 1}", "residential", xy, s, z, vidx))
    return roads


def _overpass(loop: Loop, terrain: Terrain, rng: np.random.Generator) -> Road | None:
    assert loop.underpass_m is not None
    i = round(loop.underpass_m / LOOP_STEP_M)
    p = loop.xy_m[i]
    hd = loop.heading_rad[i] + np.pi / 2 + rng.uniform(-0.25, 0.25)
    d = np.array([np.sin(hd), np.cos(hd)])
    half = 330.0
    pts = np.array([p - d * half, p + d * half])
    xy, s = _resample(pts, LOOP_STEP_M, closed=False)
    zt = terrain.height(xy[:, 0], xy[:, 1])
    z = _smooth_profile(zt, 30.0, LOOP_STEP_M, closed=False)
    clearance = 6.5
    deck = loop.z_m[i] + clearance
    u = np.abs(s - half)
    ramp = np.clip(1 - (u - 40.0) / 200.0, 0, 1)
    ramp = 0.5 - 0.5 * np.cos(np.pi * ramp)
    z = z + (deck - z[np.argmin(u)]) * ramp
    z = _smooth_profile(z, 10.0, LOOP_STEP_M, closed=False)
    vidx = _simplify_keep(xy, np.zeros(0, dtype=np.int64), 0.02)
    return Road("o1", "Kensington Overpass", "primary", xy, s, z, vidx)


# --------------------------------------------------------------------------------------------
# DEM


def _gaussian_field(
    rng: np.random.Generator, shape: tuple[int, int], corr_cells: float, sigma: float
) -> np.ndarray:
    noise = rng.standard_normal(shape)
    f = ndimage.gaussian_filter(noise, corr_cells, mode="wrap")
    return f / max(float(f.std()), 1e-12) * sigma


def _build_dem(
    world: World, terrain: Terrain, overpass: Road | None, rng: np.random.Generator
) -> None:
    """Rasterise terrain + structures + canopy + errors into a 30 m DEM (SRTM-like)."""
    from affine import Affine

    cfg = world.config
    proj = world.projection
    xy_all = np.vstack([r.xy_m for r in world.roads] + [world.access_xy_m])
    x0, y0 = xy_all.min(axis=0) - 500
    x1, y1 = xy_all.max(axis=0) + 500
    if cfg.dem_crs == "EPSG:4326":
        lon0, lat0 = proj.to_lonlat(np.array([x0]), np.array([y0]))
        lon1, lat1 = proj.to_lonlat(np.array([x1]), np.array([y1]))
        res = cfg.dem_res_deg
        west = np.floor(lon0[0] / res) * res
        north = np.ceil(lat1[0] / res) * res
        ncols = int(np.ceil((lon1[0] - west) / res))
        nrows = int(np.ceil((north - lat0[0]) / res))
        transform = Affine(res, 0.0, west, 0.0, -res, north)
        cols, rows = np.meshgrid(np.arange(ncols) + 0.5, np.arange(nrows) + 0.5)
        lon = west + cols * res
        lat = north - rows * res
        gx, gy = proj.to_xy(lon.ravel(), lat.ravel())
        cell_m = res * METRES_PER_DEGREE_EQUATOR * np.cos(np.radians(cfg.origin_lat_deg))
        crs = "EPSG:4326"
    else:
        zone = int((cfg.origin_lon_deg + 180) // 6) + 1
        epsg = (32600 if cfg.origin_lat_deg >= 0 else 32700) + zone
        crs = f"EPSG:{epsg}"
        utm = pyproj.Transformer.from_crs(proj.crs, crs, always_xy=True)
        back = pyproj.Transformer.from_crs(crs, proj.crs, always_xy=True)
        ux, uy = utm.transform(np.array([x0, x1, x0, x1]), np.array([y0, y0, y1, y1]))
        res = cfg.dem_res_m
        west = np.floor(min(ux) / res) * res
        north = np.ceil(max(uy) / res) * res
        ncols = int(np.ceil((max(ux) - west) / res))
        nrows = int(np.ceil((north - min(uy)) / res))
        transform = Affine(res, 0.0, west, 0.0, -res, north)
        cols, rows = np.meshgrid(np.arange(ncols) + 0.5, np.arange(nrows) + 0.5)
        gx, gy = back.transform((west + cols * res).ravel(), (north - rows * res).ravel())
        gx, gy = np.asarray(gx), np.asarray(gy)
        cell_m = res
    shape = (nrows, ncols)
    # SRTM samples a cell's average surface: average the terrain over the footprint
    z = np.zeros(gx.size)
    offs = (-0.25, 0.25)
    for ox in offs:
        for oy in offs:
            z += terrain.height(gx + ox * cell_m, gy + oy * cell_m)
    z = (z / 4.0).reshape(shape)
    gxr, gyr = gx.reshape(shape), gy.reshape(shape)
    # the overpass: its embankment and deck are surface features the radar sees
    if overpass is not None:
        line = shapely.LineString(overpass.xy_m)
        pts = shapely.points(gx, gy)
        dist = shapely.distance(line, pts).reshape(shape)
        along = shapely.line_locate_point(line, pts).reshape(shape)
        deck = np.interp(along, overpass.s_m, overpass.z_m)
        lift = np.clip(deck - z, 0.0, None) * np.clip(1.0 - (dist - 8.0) / 18.0, 0.0, 1.0)
        z = z + lift
    # canopy and buildings: blobs of a few to a dozen metres
    area = (gxr.max() - gxr.min()) * (gyr.max() - gyr.min())
    n_blobs = int(cfg.canopy_fraction * area / (np.pi * 70.0**2))
    canopy = np.zeros(shape)
    for _ in range(n_blobs):
        cx, cy = rng.uniform(gxr.min(), gxr.max()), rng.uniform(gyr.min(), gyr.max())
        r = rng.uniform(35.0, 110.0)
        h = rng.uniform(*cfg.canopy_height_m)
        d2 = ((gxr - cx) ** 2 + (gyr - cy) ** 2) / (r * r)
        canopy = np.maximum(canopy, h * np.exp(-(d2**3)))
    z = z + canopy
    # SRTM-like errors: correlated + white, integer metres
    z = z + _gaussian_field(rng, shape, cfg.dem_corr_length_m / cell_m, cfg.dem_corr_sigma_m)
    z = z + rng.normal(0.0, cfg.dem_white_sigma_m, shape)
    if cfg.dem_quantum_m > 0:
        z = np.round(z / cfg.dem_quantum_m) * cfg.dem_quantum_m
    if cfg.dem_void_fraction > 0:
        void = _gaussian_field(rng, shape, 1.5, 1.0) > np.quantile(
            _gaussian_field(rng, shape, 1.5, 1.0), 1 - cfg.dem_void_fraction
        )
        z[void] = np.nan
    world.dem = z.astype(np.float32)
    world.dem_transform = transform
    world.dem_crs = crs
