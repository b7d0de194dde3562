"""Candidate states of each GNSS fix: nearby segments, in each drivable direction.

Segments within the search radius come from the network's STRtree in one bulk ``dwithin``
query; the nearest points are then found with numpy over all pieces of those segments at once
(faster than one shapely call per pair, it gives the distance along the segment directly, and
it keeps every local minimum, so that a segment passing a fix twice offers both places).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from app.roads.network import RoadNetwork


@dataclass(frozen=True)
class CandidateStates:
    """Padded (T, K) arrays of HMM states, K the largest number of states of any fix.

    Attributes
    ----------
    seg : (T, K) int64, segment index, -1 in padding.
    direction : (T, K) int8, +1 / -1, 0 in padding.
    along_m : (T, K) float64, projection's distance from the segment's first vertex.
    travel_m : (T, K) float64, the same measured from the entry node in the direction of travel
        (``along_m`` for +1, ``length - along_m`` for -1).
    offset_m : (T, K) float64, perpendicular distance fix -> segment.
    log_emission : (T, K) float64, Gaussian log-likelihood of the offset up to a constant per
        fix, -inf in padding.
    """

    seg: np.ndarray
    direction: np.ndarray
    along_m: np.ndarray
    travel_m: np.ndarray
    offset_m: np.ndarray
    log_emission: np.ndarray

    @property
    def n_states(self) -> np.ndarray:
        """(T,) number of states per fix."""
        return (self.seg >= 0).sum(axis=1)


def project_on_segments(
    network: RoadNetwork,
    point_xy: np.ndarray,
    seg_index: np.ndarray,
    max_offset_m: float,
    max_overshoot_m: float = np.inf,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest points of segments to points: every local minimum of the distance along each
    segment within ``max_offset_m``, so that a road passing a fix twice (a hairpin, a loop)
    offers both places, not only the nearer one.

    Parameters
    ----------
    network : RoadNetwork
    point_xy : (P, 2) float64, metres in the network's projection.
    seg_index : (P,) int, one segment per point.
    max_offset_m : float
    max_overshoot_m : float, a point further than this beyond either end of a segment (along
        its end direction) is not on it: a car leaving a car park opposite a side street is
        not on the side street, however near its end node.

    Returns
    -------
    pair : (Q,) int, index into the inputs of each projection (sorted).
    along_m : (Q,) distance of the nearest point from the segment's first vertex.
    offset_m : (Q,) distance point -> nearest point.
    """
    n_pieces = network.vertex_offset[seg_index + 1] - network.vertex_offset[seg_index] - 1
    total = int(n_pieces.sum())
    group_start = np.cumsum(n_pieces) - n_pieces
    pair = np.repeat(np.arange(seg_index.size), n_pieces)
    piece = network.vertex_offset[seg_index][pair] + (np.arange(total) - group_start[pair])
    xy = network.vertex_xy_m
    ax = xy[piece, 0]
    ay = xy[piece, 1]
    abx = xy[piece + 1, 0] - ax
    aby = xy[piece + 1, 1] - ay
    apx = point_xy[pair, 0] - ax
    apy = point_xy[pair, 1] - ay
    ab2 = abx * abx + aby * aby
    t_raw = (apx * abx + apy * aby) / ab2
    t = np.clip(t_raw, 0.0, 1.0)
    dx = apx - t * abx
    dy = apy - t * aby
    d2 = dx * dx + dy * dy
    # Local minima of the distance along each segment: not above the previous piece and below
    # the next (ties between neighbours sharing a vertex go to the earlier piece).
    first = np.zeros(total, dtype=bool)
    first[group_start[n_pieces > 0]] = True
    last = np.roll(first, -1)
    last[-1] = True
    prev_ok = first | (d2 <= np.roll(d2, 1))
    next_ok = last | (d2 < np.roll(d2, -1))
    ab = np.sqrt(ab2)
    overshoot = np.where(first, np.maximum(-t_raw, 0.0) * ab, 0.0)
    overshoot = np.maximum(overshoot, np.where(last, np.maximum(t_raw - 1.0, 0.0) * ab, 0.0))
    inside = overshoot <= max_overshoot_m
    keep = np.flatnonzero(prev_ok & next_ok & inside & (d2 <= max_offset_m * max_offset_m))
    along = network.vertex_cum_m[piece[keep]] + t[keep] * np.sqrt(ab2[keep])
    return pair[keep], along, np.sqrt(d2[keep])


def find_candidates(
    network: RoadNetwork,
    x_m: np.ndarray,
    y_m: np.ndarray,
    sigma_m: np.ndarray,
    search_radius_m: float,
    max_candidates: int,
    max_overshoot_m: float = np.inf,
    course_deg: np.ndarray | None = None,
    max_course_diff_deg: float = 0.0,
    course_gate_offset_m: float = np.inf,
) -> CandidateStates:
    """States of every fix: up to ``max_candidates`` nearest segments within the radius, each
    in the directions its oneway flag allows.

    Parameters
    ----------
    network : RoadNetwork
    x_m, y_m : (T,) fix positions in the network's projection, NaN for missing fixes.
    sigma_m : (T,) GNSS standard deviation per fix, metres.
    search_radius_m : float
    max_candidates : int, segments per fix.
    course_deg : (T,) optional GNSS course per fix (degrees clockwise from north in the
        projection's grid), NaN where the receiver gives none (standing still).
    max_course_diff_deg, course_gate_offset_m : a state farther than ``course_gate_offset_m``
        from its fix whose direction of travel differs from the fix's course by more than
        ``max_course_diff_deg`` is dropped (0 switches the gate off): the car is moving across
        that road, on one off the map beside it, not along it.

    Returns
    -------
    CandidateStates
    """
    n_fix = x_m.size
    ok = np.flatnonzero(np.isfinite(x_m) & np.isfinite(y_m))
    points = shapely.points(x_m[ok], y_m[ok])
    if len(network.segments) and ok.size:
        hits = network.tree.query(points, predicate="dwithin", distance=search_radius_m)
    else:
        hits = np.zeros((2, 0), dtype=np.int64)
    fix = ok[hits[0]]
    seg = hits[1].astype(np.int64)
    point_xy = np.column_stack([x_m[fix], y_m[fix]])
    if fix.size:
        pair, along, offset = project_on_segments(
            network, point_xy, seg, search_radius_m, max_overshoot_m
        )
        fix, seg = fix[pair], seg[pair]
    else:
        along = offset = np.zeros(0)
    # At most max_candidates nearest projections per fix.
    order = np.lexsort((offset, fix))
    fix, seg, along, offset = fix[order], seg[order], along[order], offset[order]
    first_of_fix = np.searchsorted(fix, fix, side="left")
    rank = np.arange(fix.size) - first_of_fix
    keep = rank < max_candidates
    fix, seg, along, offset = fix[keep], seg[keep], along[keep], offset[keep]
    # One state per drivable direction.
    oneway = network.oneway[seg]
    n_dir = np.where(oneway == 0, 2, 1)
    rep = np.repeat(np.arange(fix.size), n_dir)
    second = np.zeros(rep.size, dtype=bool)
    second[1:] = rep[1:] == rep[:-1]
    direction = np.where(second | (oneway[rep] < 0), -1, 1).astype(np.int8)
    s_fix, s_seg, s_along, s_offset = fix[rep], seg[rep], along[rep], offset[rep]
    if course_deg is not None and max_course_diff_deg > 0 and s_fix.size:
        # the segment's direction anywhere within the fix's error of the projection (an error
        # as large sideways as the offset is as large along the road): on a bend the nearest
        # point's tangent is not the car's
        length = network.length_m[s_seg]
        diff = np.full(s_fix.size, np.inf)
        for shift in (-1.0, 0.0, 1.0):
            at = np.clip(s_along + shift * s_offset, 0.0, length)
            gx, gy = network.direction_xy_at(s_seg, at)
            heading = np.degrees(np.arctan2(gx * direction, gy * direction))
            diff = np.minimum(diff, np.abs((course_deg[s_fix] - heading + 180.0) % 360.0 - 180.0))
        across = (s_offset > course_gate_offset_m) & (diff > max_course_diff_deg)  # NaN: kept
        keep_dir = ~across
        s_fix, s_seg, s_along, s_offset = (
            s_fix[keep_dir],
            s_seg[keep_dir],
            s_along[keep_dir],
            s_offset[keep_dir],
        )
        direction = direction[keep_dir]
    col = np.arange(s_fix.size) - np.searchsorted(s_fix, s_fix, side="left")
    k = int(col.max()) + 1 if col.size else 1

    seg_tk = np.full((n_fix, k), -1, dtype=np.int64)
    dir_tk = np.zeros((n_fix, k), dtype=np.int8)
    along_tk = np.full((n_fix, k), np.nan)
    offset_tk = np.full((n_fix, k), np.nan)
    seg_tk[s_fix, col] = s_seg
    dir_tk[s_fix, col] = direction
    along_tk[s_fix, col] = s_along
    offset_tk[s_fix, col] = s_offset
    length = np.where(seg_tk >= 0, network.length_m[np.maximum(seg_tk, 0)], np.nan)
    travel_tk = np.where(dir_tk > 0, along_tk, length - along_tk)
    z = offset_tk / sigma_m[:, None]
    log_emission = np.where(seg_tk >= 0, -0.5 * z * z, -np.inf)
    return CandidateStates(seg_tk, dir_tk, along_tk, travel_tk, offset_tk, log_emission)
