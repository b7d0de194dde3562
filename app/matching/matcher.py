"""`match_trip`: GNSS fixes and the odometer of one trip onto the road network.

1. Candidates (`app.matching.candidates`): segments within ``search_radius_m`` of each fix,
   at most ``max_candidates``, one state per drivable direction; Gaussian emission on the
   perpendicular offset with sigma = ``gps_sigma_m`` or the fix's reported accuracy clipped to
   [``min_sigma_m``, ``max_sigma_m``]. With the fixes' GNSS course, a state farther than
   ``course_gate_offset_m`` whose direction differs from the course by more than
   ``max_course_diff_deg`` is none (a car on a road off the map beside a mapped one).
2. Viterbi over the states with transitions that compare the route distance with the
   odometer delta (`app.matching.hmm`); chains break where a fix has no candidate or no
   transition is possible, so stretches off the network stay unmatched instead of being forced
   onto a road; a chain of fewer than three fixes, or of fewer than three inside a segment
   (the rest beyond its end node), stays unmatched too. Fixes without a position (NaN) are
   skipped, so an outage is bridged.
3. Per chain, the route through the matched segments (shortest routes fill the gaps between
   fixes) and a robust fit of route position against the odometer (`app.matching.refine`)
   that places every IMU sample; passes shorter than ``min_pass_m`` are dropped.
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import ArrayLike

from app.matching.candidates import CandidateStates, find_candidates
from app.matching.hmm import TransitionModel, viterbi
from app.matching.params import MatchParams
from app.matching.refine import ChainRoute, GnssErrorModel, OdometerMap, chain_route, fit_chain
from app.matching.result import MatchedPass, MatchingError, MatchResult
from app.matching.routing import route_paths
from app.roads.network import RoadNetwork, TurnGraph

# A chain owns the samples up to half-way to the neighbouring fixes, but never more than this
# beyond its first and last fix (the vehicle may have left the road right after it).
_MAX_EXTEND_S = 1.0
# A chain of one or two fixes has too little behind it: nothing (or a single transition) says
# which way the vehicle went or that it was on that road at all; its fixes and samples stay
# unmatched.
_MIN_CHAIN_FIXES = 3


def _as_1d(name: str, value: ArrayLike, n: int | None = None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise MatchingError(f"{name} must be a numeric array") from None
    if arr.ndim != 1:
        raise MatchingError(f"{name} must be 1-D, got shape {arr.shape}")
    if n is not None and arr.size != n:
        raise MatchingError(f"{name} has {arr.size} values, expected {n}")
    return arr


def _check_increasing(name: str, t: np.ndarray) -> None:
    if not np.isfinite(t).all():
        raise MatchingError(f"{name} holds NaN or infinite values")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise MatchingError(f"{name} must be strictly increasing")


def _check_params(params: MatchParams) -> None:
    positive = (
        "gps_sigma_m",
        "search_radius_m",
        "transition_beta_m",
        "min_sigma_m",
        "max_sigma_m",
        "max_transition_cost",
        "odometer_slope_sd",
        "odometer_slope_change_sd",
        "odometer_slope_change_per_m",
        "gnss_tau_s",
        "gnss_white_sigma_m",
        "lane_offset_sigma_m",
    )
    for name in positive:
        value = getattr(params, name)
        if not (np.isfinite(value) and value > 0):
            raise MatchingError(f"MatchParams.{name} must be a positive number, got {value!r}")
    for name in (
        "min_pass_m",
        "max_backtrack_m",
        "odometer_rel_tolerance",
        "max_course_diff_deg",
        "course_gate_offset_m",
    ):
        value = getattr(params, name)
        if not (np.isfinite(value) and value >= 0):
            raise MatchingError(f"MatchParams.{name} must be >= 0, got {value!r}")
    if int(params.max_candidates) < 1:
        raise MatchingError(f"MatchParams.max_candidates must be >= 1, got {params.max_candidates}")
    if params.min_sigma_m > params.max_sigma_m:
        raise MatchingError("MatchParams.min_sigma_m must not exceed max_sigma_m")


def match_trip(
    network: RoadNetwork,
    fix_t_s: ArrayLike,
    fix_lon_deg: ArrayLike,
    fix_lat_deg: ArrayLike,
    sample_t_s: ArrayLike,
    odometer_m: ArrayLike,
    params: MatchParams,
    fix_accuracy_m: ArrayLike | None = None,
    fix_course_deg: ArrayLike | None = None,
) -> MatchResult:
    """Match one trip to the network.

    Parameters
    ----------
    network : RoadNetwork
    fix_t_s : (n_fixes,) strictly increasing seconds (the trip clock).
    fix_lon_deg, fix_lat_deg : (n_fixes,) WGS84 degrees; NaN marks a fix without position.
    sample_t_s : (n_samples,) strictly increasing seconds, the IMU timeline (e.g. 200 Hz).
    odometer_m : (n_samples,) distance travelled at each sample from integrated vehicle speed,
        non-decreasing, metres.
    params : MatchParams
    fix_accuracy_m : (n_fixes,) optional reported horizontal accuracy (1 sigma, metres); NaN
        where unknown.
    fix_course_deg : (n_fixes,) optional GNSS course (bearing, degrees clockwise from north);
        NaN where unknown. With it, a candidate farther than ``course_gate_offset_m`` whose
        direction differs from the course by more than ``max_course_diff_deg`` is no candidate
        (`find_candidates`).

    Returns
    -------
    MatchResult
        Fix-level fields are the HMM's choice with the fix projected onto its segment;
        sample-level fields and passes come from the odometer fit of each chain.

    Raises
    ------
    MatchingError
        Arrays of the wrong shape, unsorted times, a decreasing odometer, coordinates out of
        range, parameters out of range.

    Notes
    -----
    The transition model uses the odometer delta between fixes as the reference for the route
    distance, not the straight-line distance between the fixes (see `app.matching.hmm`).
    Chains of fewer than three fixes are left unmatched.
    """
    _check_params(params)
    t_fix = _as_1d("fix_t_s", fix_t_s)
    n_fix = t_fix.size
    lon = _as_1d("fix_lon_deg", fix_lon_deg, n_fix)
    lat = _as_1d("fix_lat_deg", fix_lat_deg, n_fix)
    t_smp = _as_1d("sample_t_s", sample_t_s)
    odo = _as_1d("odometer_m", odometer_m, t_smp.size)
    _check_increasing("fix_t_s", t_fix)
    _check_increasing("sample_t_s", t_smp)
    if not np.isfinite(odo).all():
        raise MatchingError("odometer_m holds NaN or infinite values")
    if odo.size > 1 and np.diff(odo).min() < -1e-6:
        raise MatchingError("odometer_m decreases; it must be non-decreasing")
    with np.errstate(invalid="ignore"):
        if (np.abs(lon) > 180).any() or (np.abs(lat) > 90).any():
            raise MatchingError("fix coordinates outside lon [-180, 180], lat [-90, 90]")
    sigma = np.full(n_fix, float(params.gps_sigma_m))
    if fix_accuracy_m is not None:
        acc = _as_1d("fix_accuracy_m", fix_accuracy_m, n_fix)
        good = np.isfinite(acc) & (acc > 0)
        sigma[good] = np.clip(acc[good], params.min_sigma_m, params.max_sigma_m)
    course = None
    if fix_course_deg is not None:
        course = _as_1d("fix_course_deg", fix_course_deg, n_fix)

    n_smp = t_smp.size
    result = MatchResult(
        segment_index=np.full(n_smp, -1, dtype=np.int32),
        direction=np.zeros(n_smp, dtype=np.int8),
        distance_m=np.full(n_smp, np.nan),
        fix_segment_index=np.full(n_fix, -1, dtype=np.int32),
        fix_direction=np.zeros(n_fix, dtype=np.int8),
        fix_distance_m=np.full(n_fix, np.nan),
        fix_offset_m=np.full(n_fix, np.nan),
        passes=[],
    )
    if n_fix == 0 or n_smp == 0 or not len(network.segments):
        return result

    # Fixes without a position are no observation at all: the HMM runs over the others, so a
    # GNSS outage (a tunnel) is bridged by the odometer where the route allows. A fix that has
    # a position but no road near it does break the chain.
    present = np.flatnonzero(np.isfinite(lon) & np.isfinite(lat))
    if present.size == 0:
        return result
    t_fix, sigma = t_fix[present], sigma[present]
    x, y = network.projection.to_xy(lon[present], lat[present])
    states = find_candidates(
        network,
        x,
        y,
        sigma,
        params.search_radius_m,
        params.max_candidates,
        params.max_end_overshoot_m,
        None if course is None else course[present],
        params.max_course_diff_deg,
        params.course_gate_offset_m,
    )
    odo_fix = np.interp(t_fix, t_smp, odo)
    model = TransitionModel(
        beta_m=params.transition_beta_m,
        odometer_rel_tolerance=params.odometer_rel_tolerance,
        max_backtrack_m=params.max_backtrack_m,
        max_cost=params.max_transition_cost,
    )
    state, chain = viterbi(network, states, odo_fix, model)
    if params.drop_junction_visits and (chain >= 0).any():
        back = _junction_visits(network, states, state, chain, params.max_end_overshoot_m)
        state[back] = -1
        chain[back] = -1
    if (chain >= 0).any():
        size = np.bincount(chain[chain >= 0])
        # ... nor does a chain of which fewer fixes project inside a segment: fixes beyond a
        # segment's end node (within max_end_overshoot_m) say where the vehicle is not, so a
        # chain of those alone (a car waiting on a road off the map in line with a side
        # street, then turning away) was never seen on the segment
        on = state >= 0
        col_on = np.maximum(state, 0)
        travel_on = np.take_along_axis(states.travel_m, col_on[:, None], axis=1)[:, 0]
        seg_on = np.take_along_axis(states.seg, col_on[:, None], axis=1)[:, 0]
        seg_len = network.length_m[np.maximum(seg_on, 0)]
        inside = on & (travel_on > 1e-6) & (travel_on < seg_len - 1e-6)
        n_inside = np.bincount(chain[chain >= 0], weights=inside[chain >= 0], minlength=size.size)
        c = np.maximum(chain, 0)
        short = (chain >= 0) & ((size[c] < _MIN_CHAIN_FIXES) | (n_inside[c] < _MIN_CHAIN_FIXES))
        state[short] = -1
        chain[short] = -1

    matched = np.flatnonzero(state >= 0)
    col = state[matched]
    seg = states.seg[matched, col]
    direction = states.direction[matched, col]
    travel = states.travel_m[matched, col]
    out = present[matched]
    result.fix_segment_index[out] = seg
    result.fix_direction[out] = direction
    result.fix_distance_m[out] = states.along_m[matched, col]
    result.fix_offset_m[out] = states.offset_m[matched, col]
    if matched.size == 0:
        return result

    # Direction of travel and signed sideways offset (left positive) of each matched fix.
    along = states.along_m[matched, col]
    qx, qy = network.xy_at(seg, along)
    gx, gy = network.direction_xy_at(seg, along)
    tangent = np.column_stack([gx, gy]) * direction[:, None]
    side = tangent[:, 0] * (y[matched] - qy) - tangent[:, 1] * (x[matched] - qx)
    error_model = GnssErrorModel(
        correlated_sigma_m=float(
            np.sqrt(max(params.gps_sigma_m**2 - params.gnss_white_sigma_m**2, 1.0))
        ),
        tau_s=params.gnss_tau_s,
        white_sigma_m=params.gnss_white_sigma_m,
        lane_sigma_m=params.lane_offset_sigma_m,
        slope_sd=params.odometer_slope_sd,
        slope_change_sd=params.odometer_slope_change_sd,
        slope_change_per_m=params.odometer_slope_change_per_m,
    )

    paths, same_item = _gap_routes(network, states, state, chain, odo_fix, model)
    chain_ids = chain[matched]
    bounds = np.flatnonzero(np.r_[True, chain_ids[1:] != chain_ids[:-1], True])
    path_pos = 0
    for lo, hi in itertools.pairwise(bounds):
        fixes = matched[lo:hi]
        same = same_item[lo : hi - 1]
        n_paths = int((~same).sum())
        route = chain_route(
            network,
            fixes,
            seg[lo:hi],
            direction[lo:hi],
            travel[lo:hi],
            same,
            paths[path_pos : path_pos + n_paths],
        )
        path_pos += n_paths
        g = fit_chain(
            odo_fix[fixes],
            route.fix_route_m,
            side[lo:hi],
            tangent[lo:hi],
            t_fix[fixes],
            ~route.fix_at_end if (~route.fix_at_end).sum() >= 2 else np.ones(fixes.size, bool),
            error_model,
        )
        _place_samples(network, route, g, t_fix, t_smp, odo, params, result)
    return result


def _junction_visits(
    network: RoadNetwork,
    states: CandidateStates,
    state: np.ndarray,
    chain: np.ndarray,
    near_m: float,
) -> np.ndarray:
    """(T,) bool: the fixes of every chain that is one visit of one segment (one direction)
    all of whose fixes lie within `near_m` of the same node of it.

    Such a chain never shows the car farther along the segment than the GNSS error at the
    junction, and the chain breaks at both ends (no transition leads on): the car was at the
    junction, not on the segment (a car waiting at the yield line of a road off the map in line
    with a side street, then turning onto the main road, its fixes scattered a few metres into
    the side street; docs/method.md, "Situations where real drives show error").
    """
    out = np.zeros(state.size, dtype=bool)
    fix = np.flatnonzero(state >= 0)
    if fix.size == 0:
        return out
    col = state[fix]
    seg = states.seg[fix, col]
    direc = states.direction[fix, col]
    travel = states.travel_m[fix, col]
    ch = chain[fix]
    bounds = np.r_[0, np.flatnonzero(ch[1:] != ch[:-1]) + 1, fix.size]
    for a, b in itertools.pairwise(bounds.tolist()):
        if (seg[a:b] != seg[a]).any() or (direc[a:b] != direc[a]).any():
            continue
        length = float(network.length_m[seg[a]])
        if min(float(travel[a:b].max()), length - float(travel[a:b].min())) <= near_m:
            out[fix[a:b]] = True
    return out


def _gap_routes(
    network: RoadNetwork,
    states: CandidateStates,
    state: np.ndarray,
    chain: np.ndarray,
    odo_fix: np.ndarray,
    model: TransitionModel,
) -> tuple[list[list[tuple[int, int]]], np.ndarray]:
    """For consecutive matched fixes of one chain: whether they share a route item, and the
    segments between them where they do not.

    Returns the paths (one per False, in order) and ``same_item`` of length n_matched - 1
    (entries across chain boundaries are True and carry no path).
    """
    matched = np.flatnonzero(state >= 0)
    col = state[matched]
    seg = states.seg[matched, col]
    direction = states.direction[matched, col]
    travel = states.travel_m[matched, col]
    linked = chain[matched[1:]] == chain[matched[:-1]]
    same_item = ~linked | (
        (seg[1:] == seg[:-1])
        & (direction[1:] == direction[:-1])
        & (travel[1:] >= travel[:-1] - model.max_backtrack_m)
    )
    k = np.flatnonzero(~same_item)
    state_i = TurnGraph.state(seg[k], direction[k])
    state_j = TurnGraph.state(seg[k + 1], direction[k + 1])
    d_odo = odo_fix[matched[k + 1]] - odo_fix[matched[k]]
    beta = model.beta_m + model.odometer_rel_tolerance * d_odo
    # The Viterbi found a route within this (see hmm.transition_log_prob).
    limit = d_odo + model.max_cost * beta + network.length_m[seg[k]] + 1.0
    return route_paths(network.turn_graph, state_i, state_j, limit), same_item


def _place_samples(
    network: RoadNetwork,
    route: ChainRoute,
    g: OdometerMap,
    t_fix: np.ndarray,
    t_smp: np.ndarray,
    odo: np.ndarray,
    params: MatchParams,
    result: MatchResult,
) -> None:
    fixes = route.fixes
    first, last = int(fixes[0]), int(fixes[-1])
    half_before = 0.5 * (t_fix[first] - t_fix[first - 1]) if first > 0 else _MAX_EXTEND_S
    half_after = 0.5 * (t_fix[last + 1] - t_fix[last]) if last + 1 < t_fix.size else _MAX_EXTEND_S
    t_lo = t_fix[first] - min(half_before, _MAX_EXTEND_S)
    t_hi = t_fix[last] + min(half_after, _MAX_EXTEND_S)
    s0 = int(np.searchsorted(t_smp, t_lo, side="left"))
    s1 = int(np.searchsorted(t_smp, t_hi, side="left"))
    if s1 <= s0:
        return
    # The vehicle never drives backwards: keep S non-decreasing (the odometer is).
    s_route = np.maximum.accumulate(g(odo[s0:s1], is_sorted=True))
    starts = route.item_start_m
    # S is sorted, so the item boundaries are found in S (one search per item, not per sample):
    # item r holds the samples with starts[r] <= S < starts[r + 1]; the last also S == end.
    bounds = np.searchsorted(s_route, starts, side="left")
    bounds[-1] = np.searchsorted(s_route, starts[-1], side="right")
    for k in np.flatnonzero(bounds[1:] > bounds[:-1]).tolist():
        a, b = int(bounds[k]), int(bounds[k + 1])
        s = int(route.item_seg[k])
        d = int(route.item_dir[k])
        length = float(network.length_m[s])
        travel = np.clip(s_route[a:b] - starts[k], 0.0, length)
        if travel[-1] - travel[0] < params.min_pass_m:
            continue
        sl = slice(s0 + a, s0 + b)
        result.segment_index[sl] = s
        result.direction[sl] = d
        result.distance_m[sl] = travel if d > 0 else length - travel
        result.passes.append(MatchedPass(segment_index=s, direction=d, start=s0 + a, stop=s0 + b))
