"""HMM map matching on the real Monaco network with simulated drives of known truth."""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import numpy as np
import pytest
import shapely

from app.matching import MatchingError, MatchResult, match_trip
from app.matching.params import MatchParams
from app.roads import RoadNetwork, build_network, read_roads, roads_from_geojson

try:
    from geo_helpers import (
        Drive,
        far_apart_nodes,
        route_through,
        shared_file,
        simulate_drive,
    )
except ImportError:  # tests collected as a package
    from tests.geo_helpers import (
        Drive,
        far_apart_nodes,
        route_through,
        shared_file,
        simulate_drive,
    )

PARAMS = MatchParams()


@cache
def monaco() -> RoadNetwork:
    return build_network(read_roads(shared_file("osm-srtm-monaco/monaco.osm.gz")))


@cache
def long_route() -> tuple[tuple[int, int], ...]:
    """Shortest route between two far-apart nodes of Monaco (about 5.6 km)."""
    net = monaco()
    a, b = far_apart_nodes(net, seed=0)
    return tuple(route_through(net, [a, b]))


@cache
def drive(seed: int, **kwargs: float) -> Drive:
    scale = 1.01 if seed % 2 else 0.99  # speed with a 1 % scale error, either sign
    return simulate_drive(monaco(), list(long_route()), seed=seed, odometer_scale=scale, **kwargs)


@cache
def matched(seed: int, **kwargs: float) -> MatchResult:
    d = drive(seed, **kwargs)
    return run(d)


def run(d: Drive, params: MatchParams = PARAMS, **kwargs: object) -> MatchResult:
    return match_trip(
        monaco(),
        d.fix_t_s,
        d.fix_lon_deg,
        d.fix_lat_deg,
        d.sample_t_s,
        d.odometer_m,
        params,
        **kwargs,  # type: ignore[arg-type]
    )


def on_truth(d: Drive, r: MatchResult) -> np.ndarray:
    return (r.segment_index == d.true_seg) & (r.direction == d.true_dir)


def along_error_on_grid(d: Drive, r: MatchResult, grid_m: np.ndarray) -> np.ndarray:
    """Signed along-travel error of the per-sample distance at true route positions."""
    ok = on_truth(d, r)
    err = np.where(ok, (r.distance_m - d.true_dist_m) * d.true_dir, np.nan)
    k = np.clip(np.searchsorted(d.true_route_m, grid_m), 0, d.true_route_m.size - 1)
    return err[k]


# --------------------------------------------------------------------------- the route itself
def test_the_test_route_is_long_and_mixed() -> None:
    net = monaco()
    items = long_route()
    length = net.length_m[[s for s, _ in items]]
    assert length.sum() > 4000.0
    against = sum(float(net.length_m[s]) for s, d in items if d < 0)
    assert against > 300.0  # part of it is driven against the segment geometry
    assert sum(1 for s, _ in items if net.oneway[s] != 0) > 5


# --------------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_samples_on_the_right_segment_and_direction(seed: int) -> None:
    d, r = drive(seed), matched(seed)
    ok = on_truth(d, r)
    assert ok.mean() >= 0.95
    # Driving against the geometry is recognised as such.
    against = d.true_dir < 0
    assert against.sum() > 10_000  # over a minute of driving against the geometry
    assert ok[against].mean() >= 0.95
    fixes_ok = r.fix_segment_index == d.true_seg[np.round(d.fix_t_s * 200).astype(int)]
    assert fixes_ok.mean() >= 0.9


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_along_segment_distance_error(seed: int) -> None:
    d, r = drive(seed), matched(seed)
    ok = on_truth(d, r)
    err = np.abs(r.distance_m - d.true_dist_m)[ok]
    assert np.median(err) <= 2.0
    assert np.percentile(err, 90) <= 5.0
    # The raw projection of the fixes is much worse: the refinement is what earns the bound.
    fix_k = np.round(d.fix_t_s * 200).astype(int)
    fix_ok = (r.fix_segment_index == d.true_seg[fix_k]) & (r.fix_direction == d.true_dir[fix_k])
    raw = np.abs(r.fix_distance_m - d.true_dist_m[fix_k])[fix_ok]
    assert np.median(err) < np.median(raw)


def test_stronger_slower_gnss_error_still_within_bounds() -> None:
    # The worst case of the brief: 5 m correlated error with a 60 s time constant.
    d = drive(4, gm_sigma_m=5.0, gm_tau_s=60.0)
    r = run(d)
    ok = on_truth(d, r)
    assert ok.mean() >= 0.95
    assert np.median(np.abs(r.distance_m - d.true_dist_m)[ok]) <= 2.0


@pytest.mark.parametrize(("seed_a", "seed_b"), [(0, 1), (2, 3), (1, 4)])
def test_two_drives_line_up(seed_a: int, seed_b: int) -> None:
    da, ra = drive(seed_a), matched(seed_a)
    db, rb = drive(seed_b), matched(seed_b)
    end = min(da.true_route_m[-1], db.true_route_m[-1])
    grid = np.arange(0.0, end, 1.0)
    ea = along_error_on_grid(da, ra, grid)
    eb = along_error_on_grid(db, rb, grid)
    both = np.isfinite(ea) & np.isfinite(eb)
    assert both.mean() > 0.9
    diff = np.abs(ea - eb)[both]
    assert np.median(diff) <= 2.0
    # Without refinement, the fixes of the two drives disagree by metres.
    assert np.percentile(diff, 90) <= 5.0


# --------------------------------------------------------------------------- structure
def test_passes_hand_over_at_nodes_without_overlap() -> None:
    net = monaco()
    r = matched(0)
    assert r.passes
    covered = np.zeros(r.segment_index.size, dtype=bool)
    prev = None
    for p in r.passes:
        assert 0 <= p.start < p.stop <= r.segment_index.size
        assert not covered[p.start : p.stop].any()  # no sample in two passes
        covered[p.start : p.stop] = True
        sl = slice(p.start, p.stop)
        assert (r.segment_index[sl] == p.segment_index).all()
        assert (r.direction[sl] == p.direction).all()
        length = net.length_m[p.segment_index]
        dist = r.distance_m[sl]
        assert ((dist >= 0) & (dist <= length)).all()
        travel = dist if p.direction > 0 else length - dist
        assert (np.diff(travel) >= 0).all()  # never backwards within a pass
        assert travel[-1] - travel[0] >= PARAMS.min_pass_m
        if prev is not None and prev.stop == p.start:
            # Adjacent passes meet at a node: the first leaves where the second enters.
            plen = net.length_m[prev.segment_index]
            pdist = r.distance_m[prev.stop - 1]
            ptravel = pdist if prev.direction > 0 else plen - pdist
            assert plen - ptravel < 0.2 and travel[0] < 0.2
            exit_node = (
                net.end_node[prev.segment_index]
                if prev.direction > 0
                else net.start_node[prev.segment_index]
            )
            entry_node = (
                net.start_node[p.segment_index]
                if p.direction > 0
                else net.end_node[p.segment_index]
            )
            assert exit_node == entry_node
        prev = p
    starts = [p.start for p in r.passes]
    assert starts == sorted(starts)
    assert (r.segment_index[~covered] == -1).all()
    assert (r.direction[~covered] == 0).all()
    assert np.isnan(r.distance_m[~covered]).all()
    assert r.segment_index.dtype == np.int32 and r.direction.dtype == np.int8
    assert r.matched_fraction > 0.95


def test_fix_level_results() -> None:
    net = monaco()
    d, r = drive(1), matched(1)
    m = r.fix_segment_index >= 0
    assert m.mean() > 0.98
    assert (r.fix_offset_m[m] <= PARAMS.search_radius_m).all()
    assert np.median(r.fix_offset_m[m]) < 8.0
    seg = r.fix_segment_index[m]
    assert ((r.fix_distance_m[m] >= 0) & (r.fix_distance_m[m] <= net.length_m[seg])).all()
    assert np.isin(r.fix_direction[m], [-1, 1]).all()
    assert np.isnan(r.fix_distance_m[~m]).all() and (r.fix_direction[~m] == 0).all()
    # The fix's offset is the distance to its projected point.
    x, y = net.projection.to_xy(d.fix_lon_deg[m], d.fix_lat_deg[m])
    px, py = net.xy_at(seg, r.fix_distance_m[m])
    np.testing.assert_allclose(np.hypot(x - px, y - py), r.fix_offset_m[m], atol=1e-6)


def test_a_stop_keeps_the_position() -> None:
    d = drive(5, stop_at_m=1500.0, stop_s=40.0)
    r = run(d)
    ok = on_truth(d, r)
    assert ok.mean() >= 0.95
    stopped = np.flatnonzero(np.diff(d.true_route_m) == 0)
    inner = stopped[400:-400]  # away from the moments of stopping and starting
    assert inner.size > 4000
    assert np.ptp(r.distance_m[inner]) < 0.5
    assert np.median(np.abs(r.distance_m - d.true_dist_m)[ok]) <= 2.0


def test_fix_accuracy_is_used_and_clipped() -> None:
    d = drive(2)
    good = run(d, fix_accuracy_m=np.full(d.fix_t_s.size, 5.0))
    assert on_truth(d, good).mean() >= 0.95
    # A phone that claims 0.1 m or 1 km is clipped to the sane range instead of trusted.
    wild = np.where(np.arange(d.fix_t_s.size) % 2, 0.1, 1000.0)
    wild[::7] = np.nan
    r = run(d, fix_accuracy_m=wild)
    assert on_truth(d, r).mean() >= 0.9


# --------------------------------------------------------------------------- off the network
def sea_point(net: RoadNetwork, clearance_m: float) -> tuple[float, float]:
    """A point in the plane at least ``clearance_m`` from every road (Monaco's sea)."""
    x0, y0 = net.node_xy.min(axis=0)
    x1, y1 = net.node_xy.max(axis=0)
    gx, gy = np.meshgrid(np.linspace(x0, x1, 60), np.linspace(y0, y1, 60))
    pts = shapely.points(gx.ravel(), gy.ravel())
    _, dist = net.tree.query_nearest(pts, return_distance=True, all_matches=False)
    best = int(np.argmax(dist))
    assert dist[best] > clearance_m
    return float(gx.ravel()[best]), float(gy.ravel()[best])


def test_a_stretch_off_the_network_is_not_matched() -> None:
    net = monaco()
    d = drive(6)
    cx, cy = sea_point(net, 300.0)
    t0, t1 = 200.0, 260.0
    off = (d.fix_t_s >= t0) & (d.fix_t_s < t1)
    # A 60 s track circling 200 m and more from any road (the car left the map).
    angle = np.linspace(0.0, 2 * np.pi, int(off.sum()))
    x = cx + 50.0 * np.cos(angle)
    y = cy + 50.0 * np.sin(angle)
    dist = shapely.distance(shapely.points(x, y), shapely.union_all(net.lines))
    assert dist.min() > 200.0
    lon, lat = d.fix_lon_deg.copy(), d.fix_lat_deg.copy()
    lon[off], lat[off] = net.projection.to_lonlat(x, y)
    d2 = replace(d, fix_lon_deg=lon, fix_lat_deg=lat)
    r = run(d2)
    assert (r.fix_segment_index[off] == -1).all()
    in_gap = (d.sample_t_s > t0 + 1.0) & (d.sample_t_s < t1 - 1.0)
    assert (r.segment_index[in_gap] == -1).all()
    assert np.isnan(r.distance_m[in_gap]).all()
    # Before and after, matching carries on.
    ok = on_truth(d, r)
    assert ok[d.sample_t_s < t0 - 2.0].mean() >= 0.95
    assert ok[d.sample_t_s > t1 + 10.0].mean() >= 0.95


def test_missing_fixes_are_bridged_by_the_odometer() -> None:
    d = drive(7)
    lon, lat = d.fix_lon_deg.copy(), d.fix_lat_deg.copy()
    gap = (d.fix_t_s >= 300.0) & (d.fix_t_s < 320.0)  # 20 s without a position (a tunnel)
    lon[gap] = np.nan
    lat[gap] = np.nan
    r = run(replace(d, fix_lon_deg=lon, fix_lat_deg=lat))
    assert (r.fix_segment_index[gap] == -1).all()
    ok = on_truth(d, r)
    assert ok.mean() >= 0.95
    in_gap = (d.sample_t_s > 300.0) & (d.sample_t_s < 319.0)
    assert ok[in_gap].mean() >= 0.9
    assert np.median(np.abs(r.distance_m - d.true_dist_m)[in_gap & ok]) <= 2.0


# --------------------------------------------------------------------------- one-way streets
def test_one_way_streets_are_never_matched_against_their_direction() -> None:
    net = monaco()
    results = [matched(s) for s in (0, 1, 2, 3)]
    # A wrong-way driver along a long one-way street.
    oneway = [
        i
        for i, s in enumerate(net.segments)
        if s.oneway == 1 and s.length_m > 150 and s.start_node != s.end_node
    ]
    assert oneway
    wrong_way = simulate_drive(net, [(oneway[0], -1)], seed=11, odometer_scale=1.0)
    results.append(run(wrong_way))
    for r in results:
        for seg, direction in (
            (r.segment_index, r.direction),
            (r.fix_segment_index, r.fix_direction),
        ):
            m = seg >= 0
            ow = net.oneway[seg[m]]
            assert not ((ow == 1) & (direction[m] < 0)).any()
            assert not ((ow == -1) & (direction[m] > 0)).any()
    r = results[-1]
    assert not ((r.segment_index == oneway[0]) & (r.direction == -1)).any()
    # Nor is the wrong-way driver forced onto the street in its legal direction.
    assert (r.segment_index == oneway[0]).mean() < 0.05
    assert (r.fix_segment_index == oneway[0]).mean() < 0.1


def test_direction_on_a_two_way_street_both_ways() -> None:
    net = monaco()
    two_way = [
        i
        for i, s in enumerate(net.segments)
        if s.oneway == 0 and s.length_m > 200 and s.start_node != s.end_node
    ]
    seg = two_way[0]
    for direction in (1, -1):
        d = simulate_drive(net, [(seg, direction)], seed=12 + direction, odometer_scale=1.01)
        r = run(d)
        on_seg = r.segment_index == seg
        assert on_seg.mean() > 0.9
        assert (r.direction[on_seg] == direction).all()


# --------------------------------------------------------------------------- small networks
def tiny_network(oneway_b: object = None) -> RoadNetwork:
    """A 400 m road "a" east, then "b" 300 m north from its end (a dead end)."""
    props_b: dict[str, object] = {"id": "b"}
    if oneway_b is not None:
        props_b["oneway"] = oneway_b
    doc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"id": "a"},
                "geometry": {"type": "LineString", "coordinates": [[7.40, 43.70], [7.405, 43.70]]},
            },
            {
                "type": "Feature",
                "properties": props_b,
                "geometry": {
                    "type": "LineString",
                    "coordinates": [[7.405, 43.70], [7.405, 43.7027]],
                },
            },
        ],
    }
    return build_network(roads_from_geojson(doc))


def test_u_turn_at_a_dead_end_is_followed() -> None:
    net = tiny_network()
    a, b = net.index_of("a:0"), net.index_of("b:0")
    items = [(a, 1), (b, 1), (b, -1), (a, -1)]
    d = simulate_drive(net, items, seed=3, gm_sigma_m=3.0)
    r = match_trip(net, d.fix_t_s, d.fix_lon_deg, d.fix_lat_deg, d.sample_t_s, d.odometer_m, PARAMS)
    ok = (r.segment_index == d.true_seg) & (r.direction == d.true_dir)
    assert ok.mean() >= 0.9
    assert [(p.segment_index, p.direction) for p in r.passes] == items


def test_match_rejects_bad_input() -> None:
    net = tiny_network()
    t = np.arange(5.0)
    lon = np.full(5, 7.401)
    lat = np.full(5, 43.70)
    ts = np.arange(0.0, 5.0, 0.005)
    odo = ts * 10.0
    with pytest.raises(MatchingError, match="fix_lon_deg has 4 values"):
        match_trip(net, t, lon[:4], lat, ts, odo, PARAMS)
    with pytest.raises(MatchingError, match="fix_t_s must be strictly increasing"):
        match_trip(net, t[::-1], lon, lat, ts, odo, PARAMS)
    with pytest.raises(MatchingError, match="odometer_m decreases"):
        match_trip(net, t, lon, lat, ts, odo[::-1], PARAMS)
    with pytest.raises(MatchingError, match="odometer_m has"):
        match_trip(net, t, lon, lat, ts, odo[:-1], PARAMS)
    with pytest.raises(MatchingError, match="outside lon"):
        match_trip(net, t, lon, lat + 50.0, ts, odo, PARAMS)
    with pytest.raises(MatchingError, match="fix_accuracy_m has"):
        match_trip(net, t, lon, lat, ts, odo, PARAMS, fix_accuracy_m=np.ones(3))
    with pytest.raises(MatchingError, match="must be 1-D"):
        match_trip(net, t, lon, lat, ts.reshape(-1, 2), odo, PARAMS)
    with pytest.raises(MatchingError, match=r"MatchParams\.search_radius_m"):
        match_trip(net, t, lon, lat, ts, odo, replace(PARAMS, search_radius_m=-1.0))
    with pytest.raises(MatchingError, match="max_candidates"):
        match_trip(net, t, lon, lat, ts, odo, replace(PARAMS, max_candidates=0))
    # NaN positions are missing fixes, not errors; no fixes at all leaves everything unmatched.
    nan_lon = lon.copy()
    nan_lon[2] = np.nan
    r = match_trip(net, t, nan_lon, lat, ts, odo, PARAMS)
    assert r.fix_segment_index[2] == -1
    empty = match_trip(net, np.zeros(0), np.zeros(0), np.zeros(0), ts, odo, PARAMS)
    assert (empty.segment_index == -1).all() and not empty.passes


# --------------------------------------------------------------------------- the chain fit
def test_chain_fit_separates_gnss_error_from_position_at_a_turn() -> None:
    from app.matching.refine import GnssErrorModel, fit_chain

    # 300 s at 10 m/s on a staircase: 300 m east, 300 m north, ...; a constant GNSS error of
    # 3 m east, i.e. along-track on the east legs and sideways on the north legs.
    t = np.arange(300.0)
    true_route = 10.0 * t
    odo = 1.02 * true_route  # the odometer reads 2 % long
    east = (true_route // 300.0) % 2 == 0
    tangent = np.where(east[:, None], [1.0, 0.0], [0.0, 1.0])
    err = np.array([3.0, 0.0])
    along = tangent @ err  # +3 m along the east leg, 0 on the north leg
    left = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    side = left @ err  # 0 on the east leg, -3 m (to the right) on the north leg
    model = GnssErrorModel(
        correlated_sigma_m=4.0,
        tau_s=45.0,
        white_sigma_m=1.0,
        lane_sigma_m=3.0,
        slope_sd=0.05,
        slope_change_sd=0.002,
        slope_change_per_m=2000.0,
    )
    use = np.ones(t.size, dtype=bool)
    g = fit_chain(odo, true_route + along, side, tangent, t, use, model)
    error = g(odo) - true_route
    assert np.abs(error).max() < 0.5
    # Without the sideways offsets the along-track error stays in g.
    g_blind = fit_chain(odo, true_route + along, np.zeros(t.size), tangent, t, use, model)
    assert np.median(np.abs(g_blind(odo) - true_route)) > 1.0
    assert np.median(g.slopes) == pytest.approx(1 / 1.02, abs=1e-3)
    # On a straight road alone the same error is indistinguishable from a shift of g.
    straight = np.tile([1.0, 0.0], (t.size, 1))
    g_straight = fit_chain(odo, true_route + 3.0, np.zeros(t.size), straight, t, use, model)
    assert np.median(g_straight(odo) - true_route) > 2.0


# --------------------------------------------------------------------------- the GNSS course
def true_course_deg(d: Drive, rng: np.random.Generator, noise_deg: float = 3.0) -> np.ndarray:
    """The course a receiver reports on a simulated drive: the route's tangent at each fix
    (in the direction of travel) plus noise."""
    net = monaco()
    k = np.round(d.fix_t_s * 200).astype(int)
    gx, gy = net.direction_xy_at(d.true_seg[k], d.true_dist_m[k])
    heading = np.degrees(np.arctan2(gx * d.true_dir[k], gy * d.true_dir[k]))
    return (heading + rng.normal(0.0, noise_deg, heading.size)) % 360.0


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_the_course_gate_keeps_drives_on_the_network(seed: int) -> None:
    # Turns at junctions (within the GNSS error of both segments) and noisy courses do not
    # break the matching of a drive that is on the network throughout.
    d = drive(seed)
    course = true_course_deg(d, np.random.default_rng(seed))
    r = run(d, fix_course_deg=course)
    ok = on_truth(d, r)
    assert ok.mean() >= 0.95
    assert ok.mean() >= on_truth(d, matched(seed)).mean() - 0.01


def test_a_road_off_the_map_beside_a_mapped_one_is_not_matched_with_the_course() -> None:
    # A parking lot's access road (not on the map) comes in at 40 deg to road "a" and joins it
    # at its east end, where the car turns north onto "b": for its last 45 m the access road
    # is within the search radius of "a", and without the course it is matched onto "a",
    # whose grade a pass there would then take.
    net = tiny_network()
    a, b = net.index_of("a:0"), net.index_of("b:0")
    end_x, end_y = net.xy_at(np.array([a]), np.array([float(net.length_m[a])]))
    node = np.array([float(end_x[0]), float(end_y[0])])
    ang = np.radians(40.0)
    approach = np.array([np.cos(ang), np.sin(ang)])  # heading east-north-east into the node
    v, dt = 5.0, 0.1
    s_in = np.arange(0.0, 120.0, v * dt)
    xy_in = node - (120.0 - s_in)[:, None] * approach
    s_b = np.arange(v * dt, 150.0, v * dt)
    xy_b = node + s_b[:, None] * np.array([0.0, 1.0])
    xy = np.vstack([xy_in, xy_b])
    course = np.concatenate(
        [np.full(s_in.size, 90.0 - np.degrees(ang)), np.zeros(s_b.size)]
    )  # clockwise from north
    t = np.arange(xy.shape[0]) * dt
    odo = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    fix = np.arange(0, t.size, 10)  # 1 Hz fixes, no GNSS error
    lon, lat = net.projection.to_lonlat(xy[fix, 0], xy[fix, 1])
    offset = np.abs(xy[fix, 1] - node[1])
    beside = (np.arange(fix.size) < s_in.size // 10) & (offset > 10.0) & (offset < 30.0)
    assert beside.sum() >= 5
    blind = match_trip(net, t[fix], lon, lat, t, odo, PARAMS)
    assert (blind.fix_segment_index[beside] == a).all()  # the access road taken for "a"
    r = match_trip(net, t[fix], lon, lat, t, odo, PARAMS, fix_course_deg=course[fix])
    assert (r.fix_segment_index[beside] == -1).all()
    assert not (r.segment_index[: s_in.size - 40] == a).any()  # nothing up to 20 m out
    on_b = np.arange(t.size) > s_in.size + 20
    assert (r.segment_index[on_b] == b).mean() >= 0.95
    # With the gate off the course changes nothing.
    off = match_trip(
        net,
        t[fix],
        lon,
        lat,
        t,
        odo,
        replace(PARAMS, max_course_diff_deg=0.0),
        fix_course_deg=course[fix],
    )
    assert (off.fix_segment_index == blind.fix_segment_index).all()


def _up_b_then_west_on_a(
    net, short_of_node_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """A drive up a road off the map in line with "b" into b's first node from the south (at
    5 m/s, to `short_of_node_m` short of the node), 6 s standing, then west along "a".
    Returns (t (n,) s, xy (n, 2) m, GNSS course (n,) deg, odometer (n,) m, the turn's sample)."""
    node_x, node_y = net.xy_at(np.array([net.index_of("b:0")]), np.array([0.0]))
    node = np.array([float(node_x[0]), float(node_y[0])])
    v, dt = 5.0, 0.1
    s_in = np.arange(0.0, 60.0 - short_of_node_m, v * dt)
    xy_in = node + np.column_stack([np.zeros(s_in.size), s_in - 60.0])  # north
    xy_stop = np.tile(xy_in[-1] if short_of_node_m > 0 else node, (60, 1))
    s_a = np.arange(v * dt, 200.0, v * dt)
    xy_a = node + np.column_stack([-s_a, np.zeros(s_a.size)])  # west along a
    xy = np.vstack([xy_in, xy_stop, xy_a])
    course = np.concatenate(
        [np.zeros(s_in.size), np.full(xy_stop.shape[0], np.nan), np.full(s_a.size, 270.0)]
    )
    t = np.arange(xy.shape[0]) * dt
    odo = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    return t, xy, course, odo, s_in.size + xy_stop.shape[0]


def test_a_chain_seen_only_beyond_a_segment_end_is_not_matched() -> None:
    # A car comes up a road off the map that runs in line with "b" into its first node from
    # the south, waits 3 m short of the node, then turns west onto "a". Its fixes short of the
    # node lie beyond b's end (within max_end_overshoot_m) and head along b: on their own they
    # make a chain on "b" that never projects inside it, which would give b a pass of the
    # off-map road's grade. Such a chain is no evidence of b: it stays unmatched.
    net = tiny_network()
    a, b = net.index_of("a:0"), net.index_of("b:0")
    t, xy, course, odo, turn = _up_b_then_west_on_a(net, short_of_node_m=3.0)
    fix = np.arange(0, t.size, 10)
    lon, lat = net.projection.to_lonlat(xy[fix, 0], xy[fix, 1])
    r = match_trip(net, t[fix], lon, lat, t, odo, PARAMS, fix_course_deg=course[fix])
    assert not (r.fix_segment_index == b).any()
    assert not (r.segment_index == b).any()
    assert not any(p.segment_index == b for p in r.passes)
    on_a = np.arange(t.size) > turn + 30
    assert (r.segment_index[on_a] == a).mean() >= 0.95


def test_a_chain_that_never_leaves_a_junction_is_not_matched() -> None:
    # A car comes up a road off the map in line with "b" into b's first node from the south,
    # waits at the node (a yield line), then turns west onto "a"; its GNSS error is 5 m north
    # until it has turned. The fixes up to the turn project 0-5 m into b, heading along it, and
    # no transition leads from them onto a (the car would have driven backwards out of b): a
    # chain of its own on b, every fix within max_end_overshoot_m of b's first node, which
    # would give b a pass of the off-map road's grade (docs/method.md, "Situations where real
    # drives show error", item 5). It never shows the car farther along b than the GNSS error
    # at the junction: it stays unmatched, and the drive along a keeps its match.
    net = tiny_network()
    a, b = net.index_of("a:0"), net.index_of("b:0")
    t, xy, course, odo, turn = _up_b_then_west_on_a(net, short_of_node_m=0.0)
    fix = np.arange(0, t.size, 10)
    north = np.interp(t[fix], [0.0, t[turn], t[turn + 30]], [5.0, 5.0, 0.0])
    lon, lat = net.projection.to_lonlat(xy[fix, 0], xy[fix, 1] + north)
    kept = match_trip(
        net,
        t[fix],
        lon,
        lat,
        t,
        odo,
        replace(PARAMS, drop_junction_visits=False),
        fix_course_deg=course[fix],
    )
    assert (kept.fix_segment_index == b).sum() >= 3  # the chain on b without the rule
    r = match_trip(net, t[fix], lon, lat, t, odo, PARAMS, fix_course_deg=course[fix])
    assert not (r.fix_segment_index == b).any()
    assert not any(p.segment_index == b for p in r.passes)
    on_a = np.arange(t.size) > turn + 40
    assert (r.segment_index[on_a] == a).mean() >= 0.95
