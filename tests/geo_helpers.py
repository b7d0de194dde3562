"""Shared test code for roads, elevation and matching: the real data folder and synthetic drives."""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from scipy.sparse.csgraph import dijkstra

from app.roads import RoadNetwork


def shared_data_dir() -> Path:
    """The read-only real-data folder (see tests/shared_data.py for where it is looked up)."""
    from shared_data import shared_data_dir as find

    found = find()
    return found if found is not None else Path(__file__).resolve().parents[2] / "shared" / "data"


def shared_file(relative: str) -> Path:
    """A file of the real-data folder; skips the test when the folder itself is absent.

    A missing file inside a present folder is a failure, not a skip, and so is a missing folder
    in CI (``CI=true``), where the data must be provided.
    """
    root = shared_data_dir()
    if not root.is_dir():
        reason = f"real test data folder {root} is absent (set ROADGRADE_SHARED_DATA)"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(reason)
        pytest.skip(reason)
    path = root / relative
    assert path.exists(), f"{path} is missing from the shared data folder"
    return path


# --------------------------------------------------------------------------- synthetic drives
@dataclass(frozen=True)
class Drive:
    """A simulated trip with its truth.

    Fix arrays are (n_fixes,), sample arrays (n_samples,) on the IMU timeline. ``true_*`` give
    the segment, direction and distance along the segment geometry of the vehicle; the route
    coordinate is the distance driven along the route from its start.
    """

    fix_t_s: np.ndarray
    fix_lon_deg: np.ndarray
    fix_lat_deg: np.ndarray
    sample_t_s: np.ndarray
    odometer_m: np.ndarray
    true_seg: np.ndarray
    true_dir: np.ndarray
    true_dist_m: np.ndarray
    true_route_m: np.ndarray
    fix_true_route_m: np.ndarray
    fix_error_m: np.ndarray  # (n_fixes, 2) east/north GNSS error applied


def route_through(network: RoadNetwork, nodes: list[int]) -> list[tuple[int, int]]:
    """(segment, direction) items of the shortest routes through the given nodes in turn."""
    graph = network.graph
    items: list[tuple[int, int]] = []
    for a, b in itertools.pairwise(nodes):
        _, pred = dijkstra(graph.matrix, directed=True, indices=a, return_predecessors=True)
        path = [b]
        while path[-1] != a:
            prev = int(pred[path[-1]])
            assert prev >= 0, f"node {b} is not reachable from {a}"
            path.append(prev)
        path.reverse()
        items.extend(graph.edge(u, v) for u, v in itertools.pairwise(path))
    return items


def random_walk(network: RoadNetwork, length_m: float, seed: int) -> list[tuple[int, int]]:
    """(segment, direction) items of a random drive of at least ``length_m``: at every node a
    random allowed turn of the turn graph (no U-turns except at dead ends)."""
    rng = np.random.default_rng(seed)
    turns = network.turn_graph.matrix
    allowed = np.flatnonzero(network.turn_graph.allowed)
    state = int(rng.choice(allowed))
    items: list[tuple[int, int]] = []
    total = 0.0
    while total < length_m:
        seg, direction = state // 2, 1 if state % 2 == 0 else -1
        items.append((seg, direction))
        total += float(network.length_m[seg])
        nxt = turns.indices[turns.indptr[state] : turns.indptr[state + 1]]
        state = int(rng.choice(nxt)) if nxt.size else int(rng.choice(allowed))
        if not nxt.size:  # a one-way dead end: start again elsewhere
            items.clear()
            total = 0.0
    return items


def far_apart_nodes(network: RoadNetwork, seed: int = 0) -> tuple[int, int]:
    """Two nodes far apart by route (double sweep of Dijkstra from a random node)."""
    rng = np.random.default_rng(seed)
    graph = network.graph.matrix
    start = int(rng.integers(len(network.node_xy)))
    end = start
    for _ in range(2):
        dist = dijkstra(graph, directed=True, indices=start)
        end = int(np.argmax(np.where(np.isfinite(dist), dist, -1)))
        back = dijkstra(graph.T, directed=True, indices=end)  # from every node to `end`
        start = int(np.argmax(np.where(np.isfinite(back), back, -1)))
    return start, end


def gauss_markov(
    n: int, dt_s: float, sigma_m: float, tau_s: float, rng: np.random.Generator
) -> np.ndarray:
    """(n, 2) first-order Gauss-Markov error, stationary with std sigma_m per axis."""
    phi = np.exp(-dt_s / tau_s)
    out = np.empty((n, 2))
    out[0] = rng.normal(0.0, sigma_m, 2)
    drive = rng.normal(0.0, sigma_m * np.sqrt(1 - phi * phi), (n, 2))
    for k in range(1, n):
        out[k] = phi * out[k - 1] + drive[k]
    return out


def simulate_drive(
    network: RoadNetwork,
    items: list[tuple[int, int]],
    *,
    seed: int,
    gm_sigma_m: float = 4.0,
    gm_tau_s: float = 45.0,
    white_sigma_m: float = 1.0,
    odometer_scale: float = 1.01,
    fix_rate_hz: float = 1.0,
    imu_rate_hz: float = 200.0,
    stop_at_m: float | None = None,
    stop_s: float = 0.0,
) -> Drive:
    """Drive a route at a smoothly varying 7-14 m/s and simulate GNSS fixes and the odometer.

    GNSS error: Gauss-Markov (sigma per axis ``gm_sigma_m``, time constant ``gm_tau_s``) plus
    white noise; the odometer is the true distance times ``odometer_scale``.
    """
    rng = np.random.default_rng(seed)
    seg = np.array([s for s, _ in items])
    direc = np.array([d for _, d in items])
    lengths = network.length_m[seg]
    starts = np.concatenate(([0.0], np.cumsum(lengths)))
    total = float(starts[-1])
    dt = 1.0 / imu_rate_hz
    # Speed: a random smooth profile, optionally a stop.
    n_guess = int(total / 5.0 / dt) + 10
    t = np.arange(n_guess) * dt
    phases = rng.uniform(0, 2 * np.pi, 3)
    periods = rng.uniform(20, 90, 3)
    speed = 10.5 + sum(
        1.2 * np.sin(2 * np.pi * t / p + ph) for p, ph in zip(periods, phases, strict=True)
    )
    route = np.concatenate(([0.0], np.cumsum(speed[:-1]) * dt))
    if stop_at_m is not None and stop_s > 0:
        k = int(np.searchsorted(route, stop_at_m))
        n_stop = int(stop_s / dt)
        route = np.concatenate((route[:k], np.full(n_stop, route[k]), route[k:]))[: route.size]
    n = int(np.searchsorted(route, total - 1e-6))
    route = route[:n]
    t = np.arange(n) * dt
    item = np.clip(np.searchsorted(starts, route, side="right") - 1, 0, seg.size - 1)
    travel = route - starts[item]
    along = np.where(direc[item] > 0, travel, lengths[item] - travel)
    fix_t = np.arange(0.0, t[-1], 1.0 / fix_rate_hz)
    fix_k = np.round(fix_t / dt).astype(int)
    x, y = network.xy_at(seg[item[fix_k]], along[fix_k])
    err = gauss_markov(fix_t.size, 1.0 / fix_rate_hz, gm_sigma_m, gm_tau_s, rng)
    err += rng.normal(0.0, white_sigma_m, err.shape)
    lon, lat = network.projection.to_lonlat(x + err[:, 0], y + err[:, 1])
    return Drive(
        fix_t_s=fix_t,
        fix_lon_deg=lon,
        fix_lat_deg=lat,
        sample_t_s=t,
        odometer_m=route * odometer_scale,
        true_seg=seg[item],
        true_dir=direc[item],
        true_dist_m=along,
        true_route_m=route,
        fix_true_route_m=route[fix_k],
        fix_error_m=err,
    )
