"""Road import (GeoJSON, OSM XML and PBF) and the segment graph."""

from __future__ import annotations

import bz2
import gzip
import itertools
import xml.etree.ElementTree as ET
from collections import Counter
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pyproj
import pytest
from scipy.sparse.csgraph import connected_components

from app.geodesy import GeodesyError, LocalProjection
from app.roads import (
    DRIVABLE_HIGHWAYS,
    RoadFeature,
    RoadNetwork,
    RoadsError,
    build_network,
    read_roads,
    roads_from_geojson,
    roads_from_osm,
    roads_from_osm_bytes,
)

try:
    from geo_helpers import shared_file
except ImportError:  # tests collected as a package
    from tests.geo_helpers import shared_file

MONACO_OSM = "osm-srtm-monaco/monaco.osm.gz"
ANDORRA_PBF = "osm-srtm-andorra/andorra.osm.pbf"
GEOD = pyproj.Geod(ellps="WGS84")


# --------------------------------------------------------------------------- helpers
@cache
def monaco_xml_ways() -> dict[int, tuple[dict[str, str], list[int]]]:
    """All ways of the Monaco file, parsed independently of pyosmium: id -> (tags, node refs)."""
    ways: dict[int, tuple[dict[str, str], list[int]]] = {}
    with gzip.open(shared_file(MONACO_OSM)) as fh:
        for _, elem in ET.iterparse(fh):
            if elem.tag == "way":
                tags = {t.get("k", ""): t.get("v", "") for t in elem.findall("tag")}
                refs = [int(nd.get("ref", "0")) for nd in elem.findall("nd")]
                ways[int(elem.get("id", "0"))] = (tags, refs)
                elem.clear()
    return ways


@cache
def monaco_roads() -> tuple[RoadFeature, ...]:
    return tuple(read_roads(shared_file(MONACO_OSM)))


def line_feature(fid: Any, coords: list[list[float]], **props: Any) -> dict[str, Any]:
    return {
        "type": "Feature",
        "properties": {"id": fid, **props},
        "geometry": {"type": "LineString", "coordinates": coords},
    }


def collection(*features: dict[str, Any]) -> dict[str, Any]:
    return {"type": "FeatureCollection", "features": list(features)}


def polyline_length_m(xy: np.ndarray) -> float:
    return float(np.hypot(*np.diff(xy, axis=0).T).sum())


# --------------------------------------------------------------------------- OSM: Monaco XML
def test_monaco_imports_exactly_the_drivable_ways() -> None:
    ways = monaco_xml_ways()
    highway_ways = {i: w for i, w in ways.items() if "highway" in w[0]}
    assert len(highway_ways) == 866  # the MANIFEST's count: the file is the one we think it is
    expected = {
        f"w{i}"
        for i, (tags, _) in highway_ways.items()
        if tags["highway"] in DRIVABLE_HIGHWAYS and tags.get("area") != "yes"
    }
    roads = monaco_roads()
    got = {r.road_id for r in roads}
    assert got == expected
    assert 400 < len(roads) < 866
    kinds = Counter(r.properties["highway"] for r in roads)
    assert not {"footway", "steps", "path", "pedestrian", "cycleway"} & set(kinds)
    assert kinds["residential"] > 100 and kinds["primary"] > 50
    for r in roads:
        assert r.node_ids is not None and len(r.node_ids) == len(r.coords_lonlat) >= 2
        assert np.all(np.any(np.diff(r.coords_lonlat, axis=0) != 0, axis=1))
        lon, lat = r.coords_lonlat.T
        assert np.all((lon > 7.3) & (lon < 7.6) & (lat > 43.6) & (lat < 43.8))


def test_monaco_node_ids_and_coordinates_follow_the_xml() -> None:
    ways = monaco_xml_ways()
    for r in monaco_roads():
        tags, refs = ways[int(r.road_id[1:])]
        assert r.properties["osm_way_id"] == int(r.road_id[1:])
        assert r.properties.get("name") == tags.get("name")
        dedup = [n for k, n in enumerate(refs) if k == 0 or n != refs[k - 1]]
        assert r.node_ids == tuple(dedup)


def test_monaco_oneway_tags() -> None:
    ways = monaco_xml_ways()
    seen = Counter()
    for r in monaco_roads():
        tags, _ = ways[int(r.road_id[1:])]
        oneway = tags.get("oneway")
        if oneway in ("yes", "true", "1"):
            want = 1
        elif oneway == "-1":
            want = -1
        elif oneway == "no":
            want = 0
        elif tags.get("junction") == "roundabout" or tags["highway"] == "motorway":
            want = 1
        else:
            want = 0
        assert r.oneway == want, (r.road_id, tags)
        seen[(oneway, tags.get("junction"), want)] += 1
    # The file has all three cases: tagged yes, tagged -1 and roundabouts without a tag.
    assert seen[("yes", None, 1)] > 50
    assert seen[("-1", None, -1)] >= 5
    assert seen[(None, "roundabout", 1)] >= 5


def test_monaco_split_at_intersections_only() -> None:
    roads = monaco_roads()
    net = build_network(roads)
    by_id = {r.road_id: r for r in roads}
    uses = Counter(n for r in roads for n in (r.node_ids or ()))
    ends = Counter(n for r in roads for n in (r.node_ids[0], r.node_ids[-1]) if r.node_ids)
    covered: dict[str, list[tuple[int, int]]] = {}
    for seg in net.segments:
        road_id, k = seg.segment_id.rsplit(":", 1)
        assert road_id == seg.road_id
        road = by_id[road_id]
        first = int(k)
        last = first + len(seg.coords_lonlat) - 1
        np.testing.assert_array_equal(road.coords_lonlat[first : last + 1], seg.coords_lonlat)
        ids = road.node_ids or ()
        for end in (ids[first], ids[last]):
            assert uses[end] >= 2 or end in ends, seg.segment_id  # junction or road end
        for inner in ids[first + 1 : last]:
            assert uses[inner] == 1, (seg.segment_id, inner)  # never split elsewhere
        covered.setdefault(road_id, []).append((first, last))
    # Every road is covered end to end by consecutive segments.
    for road_id, spans in covered.items():
        spans.sort()
        assert spans[0][0] == 0 and spans[-1][1] == len(by_id[road_id].coords_lonlat) - 1
        assert all(a[1] == b[0] for a, b in itertools.pairwise(spans))
    assert set(covered) == set(by_id)


def test_monaco_total_length_is_preserved_and_geodesic() -> None:
    roads = monaco_roads()
    net = build_network(roads)
    proj = net.projection
    total_roads_m = 0.0
    total_geod_m = 0.0
    for r in roads:
        x, y = proj.to_xy(r.coords_lonlat[:, 0], r.coords_lonlat[:, 1])
        total_roads_m += polyline_length_m(np.column_stack([x, y]))
        total_geod_m += GEOD.line_length(r.coords_lonlat[:, 0], r.coords_lonlat[:, 1])
    total_seg_m = float(sum(s.length_m for s in net.segments))
    assert total_seg_m == pytest.approx(total_roads_m, rel=1e-12)
    # The local plane's scale error is far below 1e-5 over a city.
    assert total_seg_m == pytest.approx(total_geod_m, rel=1e-5)
    assert 40_000 < total_seg_m < 100_000
    for s in net.segments:
        assert s.length_m == pytest.approx(polyline_length_m(s.xy_m), rel=1e-12)
        assert s.cum_m[0] == 0.0 and np.all(np.diff(s.cum_m) > 0)


def test_monaco_nodes_and_graph_are_consistent() -> None:
    net = build_network(monaco_roads())
    for s in net.segments:
        np.testing.assert_allclose(net.node_xy[s.start_node], s.xy_m[0], atol=1e-9)
        np.testing.assert_allclose(net.node_xy[s.end_node], s.xy_m[-1], atol=1e-9)
    graph = net.graph
    n_oneway = 0
    for i, s in enumerate(net.segments):
        if s.start_node == s.end_node:
            continue
        fwd = s.oneway >= 0
        bwd = s.oneway <= 0
        if fwd:
            seg, direction = graph.edge(s.start_node, s.end_node)
            assert net.length_m[seg] <= s.length_m  # the shortest parallel edge is kept
            if seg == i:
                assert direction == 1
        if not bwd:
            n_oneway += 1
            # The reverse edge exists only when another segment joins the nodes that way.
            try:
                seg, _direction = graph.edge(s.end_node, s.start_node)
                assert seg != i
            except KeyError:
                pass
    assert n_oneway > 100
    _n_comp, labels = connected_components(graph.matrix, directed=True, connection="weak")
    biggest = np.bincount(labels).max()
    assert biggest > 0.8 * len(net.node_xy)


def test_monaco_ids_are_stable_across_imports() -> None:
    path = shared_file(MONACO_OSM)
    a = build_network(read_roads(path))
    b = build_network(roads_from_osm(path))
    assert [s.segment_id for s in a.segments] == [s.segment_id for s in b.segments]
    assert all(x == y for x, y in zip(a.segments, b.segments, strict=True))
    np.testing.assert_array_equal(a.node_xy, b.node_xy)


def test_from_segments_round_trip_equals_build_network() -> None:
    net = build_network(monaco_roads())
    again = RoadNetwork.from_segments(net.rows())
    assert again.projection == net.projection
    assert len(again.segments) == len(net.segments)
    for x, y in zip(net.segments, again.segments, strict=True):
        assert x == y, x.segment_id
    np.testing.assert_array_equal(again.node_xy, net.node_xy)
    assert (again.graph.matrix != net.graph.matrix).nnz == 0


def test_osm_bytes_upload_xml_bz2_and_bad_input() -> None:
    raw = gzip.decompress(shared_file(MONACO_OSM).read_bytes())
    expected = [r.road_id for r in monaco_roads()]
    assert [r.road_id for r in roads_from_osm_bytes(raw, ".osm")] == expected
    assert [r.road_id for r in roads_from_osm_bytes(bz2.compress(raw), ".osm.bz2")] == expected
    with pytest.raises(RoadsError, match=r"cannot read OSM upload \(\.osm\)"):
        roads_from_osm_bytes(b'<osm version="0.6"><way', ".osm")
    with pytest.raises(RoadsError, match=r"\.shp"):
        roads_from_osm_bytes(raw, ".shp")
    with pytest.raises(RoadsError, match="empty"):
        roads_from_osm_bytes(b"", ".osm.pbf")


def test_osm_truncated_way_keeps_its_longest_located_run(tmp_path: Path) -> None:
    # Way 10 refers to node 4 that the extract does not hold; nodes 5..7 are the longer run.
    xml = """<?xml version='1.0' encoding='UTF-8'?>
<osm version="0.6">
  <node id="1" lat="43.70" lon="7.40"/><node id="2" lat="43.70" lon="7.401"/>
  <node id="3" lat="43.70" lon="7.402"/><node id="5" lat="43.70" lon="7.404"/>
  <node id="6" lat="43.70" lon="7.405"/><node id="7" lat="43.70" lon="7.406"/>
  <node id="8" lat="43.70" lon="7.407"/>
  <way id="10"><nd ref="1"/><nd ref="2"/><nd ref="4"/><nd ref="5"/><nd ref="6"/><nd ref="7"/>
    <nd ref="8"/><tag k="highway" v="residential"/></way>
  <way id="11"><nd ref="2"/><nd ref="3"/><tag k="highway" v="footway"/></way>
  <way id="12"><nd ref="3"/><nd ref="3"/><tag k="highway" v="service"/></way>
  <way id="13"><nd ref="1"/><nd ref="3"/><tag k="highway" v="motorway"/></way>
  <way id="14"><nd ref="1"/><nd ref="3"/><tag k="highway" v="motorway"/>
    <tag k="oneway" v="no"/></way>
  <way id="15"><nd ref="5"/><nd ref="6"/><tag k="highway" v="primary"/>
    <tag k="oneway" v="reversible"/></way>
</osm>"""
    path = tmp_path / "cut.osm"
    path.write_text(xml)
    roads = {r.road_id: r for r in read_roads(path)}
    assert set(roads) == {"w10", "w13", "w14", "w15"}  # footway and 1-point way dropped
    assert roads["w10"].node_ids == (5, 6, 7, 8)
    assert roads["w10"].properties["truncated"] is True
    assert roads["w13"].oneway == 1 and roads["w14"].oneway == 0 and roads["w15"].oneway == 0


# --------------------------------------------------------------------------- OSM: Andorra PBF
def test_andorra_pbf_imports() -> None:
    roads = read_roads(shared_file(ANDORRA_PBF))
    assert 1000 < len(roads) < 1615
    kinds = Counter(r.properties["highway"] for r in roads)
    assert set(kinds) <= DRIVABLE_HIGHWAYS
    assert kinds["residential"] == 468 and kinds["primary"] == 309 and kinds["secondary"] == 144
    net = build_network(roads)
    lon0, lat0, lon1, lat1 = net.bbox_lonlat()
    assert 1.40 < lon0 < lon1 < 1.80 and 42.40 < lat0 < lat1 < 42.70
    assert len(net.segments) > len(roads)
    _, labels = connected_components(net.graph.matrix, directed=True, connection="weak")
    assert np.bincount(labels).max() > 0.8 * len(net.node_xy)
    assert Counter(r.oneway for r in roads)[1] > 200


# --------------------------------------------------------------------------- GeoJSON
def test_geojson_cross_is_split_at_the_shared_vertex() -> None:
    doc = collection(
        line_feature("a", [[7.40, 43.70], [7.41, 43.70], [7.42, 43.70]], name="East"),
        line_feature(17, [[7.41, 43.69], [7.41, 43.70], [7.41, 43.71]], oneway="yes"),
        line_feature(3.0, [[7.42, 43.70], [7.43, 43.70]], oneway=-1),
    )
    roads = roads_from_geojson(doc)
    assert [r.road_id for r in roads] == ["a", "17", "3"]
    assert [r.oneway for r in roads] == [0, 1, -1]
    assert roads[0].properties["name"] == "East"
    assert roads[0].node_ids is None
    net = build_network(roads)
    assert [s.segment_id for s in net.segments] == ["a:0", "a:1", "17:0", "17:1", "3:0"]
    assert len(net.node_xy) == 6  # five road ends (one shared by "a" and "3") and the crossing
    centre = net.segment("a:0").end_node
    assert net.segment("a:1").start_node == centre
    assert net.segment("17:0").end_node == centre == net.segment("17:1").start_node
    assert net.segment("a:1").end_node == net.segment("3:0").start_node
    assert net.segment("17:0").oneway == 1 and net.segment("3:0").oneway == -1
    with pytest.raises(KeyError, match="nope:0"):
        net.index_of("nope:0")


def test_geojson_road_using_a_vertex_twice_is_split_there() -> None:
    # A lollipop: out, round a loop and back through the same vertex.
    ring = [[7.40, 43.70], [7.41, 43.70], [7.42, 43.71], [7.42, 43.69], [7.41, 43.70]]
    roads = roads_from_geojson(collection(line_feature("loop", ring)))
    net = build_network(roads)
    assert [s.segment_id for s in net.segments] == ["loop:0", "loop:1"]
    loop = net.segment("loop:1")
    assert loop.start_node == loop.end_node == net.segment("loop:0").end_node
    # A closed loop is not a routing edge, the stem is in both directions.
    assert net.graph.matrix.nnz == 2


def test_geojson_multilinestring_and_feature_level_id() -> None:
    doc = collection(
        {
            "type": "Feature",
            "id": 42,
            "properties": {"highway": "primary", "oneway": True},
            "geometry": {
                "type": "MultiLineString",
                "coordinates": [
                    [[7.40, 43.70, 12.0], [7.41, 43.70, 13.0]],
                    [[7.41, 43.70], [7.41, 43.70], [7.41, 43.71]],
                ],
            },
        },
        {
            "type": "Feature",
            "properties": {"id": "single"},
            "geometry": {"type": "MultiLineString", "coordinates": [[[7.5, 43.7], [7.6, 43.7]]]},
        },
    )
    roads = roads_from_geojson(doc)
    assert [r.road_id for r in roads] == ["42#0", "42#1", "single"]
    assert roads[0].oneway == 1 and roads[0].properties["source_id"] == "42"
    assert roads[1].coords_lonlat.shape == (2, 2)  # duplicate dropped, z ignored
    net = build_network(roads)
    assert net.segment("42#0:0").end_node == net.segment("42#1:0").start_node


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"type": "Feature"}, "FeatureCollection"),
        ([1, 2], "FeatureCollection"),
        (collection(line_feature(None, [[0, 0], [1, 1]])), r"feature 0: no 'id'"),
        (collection(line_feature(True, [[0, 0], [1, 1]])), "boolean"),
        (collection(line_feature("", [[0, 0], [1, 1]])), "empty"),
        (
            collection(line_feature("x", [[0, 0], [1, 1]]), line_feature("x", [[1, 1], [2, 2]])),
            r"feature 1 \(id 'x'\): duplicate id, also used by feature 0",
        ),
        (
            collection(line_feature(1, [[0, 0], [1, 1]]), line_feature(1.0, [[1, 1], [2, 2]])),
            "duplicate id",
        ),
        (
            collection(
                {
                    "type": "Feature",
                    "properties": {"id": "p"},
                    "geometry": {"type": "Point", "coordinates": [0, 0]},
                }
            ),
            r"id 'p'.*'Point'.*LineString",
        ),
        (
            collection({"type": "Feature", "properties": {"id": "g"}, "geometry": None}),
            "no geometry",
        ),
        (collection(line_feature("r", [[0, 0], [181, 1]])), r"id 'r'.*position 1.*outside"),
        (collection(line_feature("r", [[0, 95], [1, 1]])), r"position 0.*outside"),
        (collection(line_feature("r", [[0, 0], [float("nan"), 1]])), "outside"),
        (collection(line_feature("r", [[0, 0], ["a", 1]])), r"position 1 .* not \[lon, lat\]"),
        (collection(line_feature("r", [[0, 0]])), r"id 'r'.*fewer than 2 distinct points"),
        (collection(line_feature("r", [[5, 5], [5, 5]])), "fewer than 2 distinct points"),
        (collection(line_feature("r", [[0, 0], [1, 1]], oneway="maybe")), "oneway 'maybe'"),
        (collection(line_feature("r", [[0, 0], [1, 1]], oneway=2)), "oneway 2"),
    ],
)
def test_geojson_bad_input_raises_roads_error(doc: Any, message: str) -> None:
    with pytest.raises(RoadsError, match=message):
        roads_from_geojson(doc)


def test_read_roads_dispatch_and_file_errors(tmp_path: Path) -> None:
    doc = collection(line_feature("a", [[7.40, 43.70], [7.41, 43.70]]))
    plain = tmp_path / "roads.geojson"
    plain.write_bytes(orjson.dumps(doc))
    packed = tmp_path / "roads.json.gz"
    packed.write_bytes(gzip.compress(orjson.dumps(doc)))
    assert read_roads(plain) == read_roads(packed) == roads_from_geojson(doc)
    bad = tmp_path / "bad.geojson"
    bad.write_text("{not json")
    with pytest.raises(RoadsError, match="not valid JSON"):
        read_roads(bad)
    notgz = tmp_path / "bad.geojson.gz"
    notgz.write_text("plain")
    with pytest.raises(RoadsError, match="compressed"):
        read_roads(notgz)
    with pytest.raises(RoadsError, match="unknown type"):
        read_roads(tmp_path / "roads.shp")
    with pytest.raises(RoadsError, match="not found"):
        read_roads(tmp_path / "missing.geojson")
    with pytest.raises(RoadsError, match="not found"):
        read_roads(tmp_path / "missing.osm.pbf")


def test_build_network_rejects_bad_features() -> None:
    ok = RoadFeature("a", np.array([[7.4, 43.7], [7.41, 43.7]]), 0, {})
    with pytest.raises(RoadsError, match="no road features"):
        build_network([])
    with pytest.raises(RoadsError, match=r"road 1 \(id 'a'\): duplicate road id"):
        build_network([ok, ok])
    with pytest.raises(RoadsError, match="oneway 3"):
        build_network([RoadFeature("b", ok.coords_lonlat, 3, {})])
    with pytest.raises(RoadsError, match="fewer than 2 distinct"):
        build_network([RoadFeature("c", np.array([[7.4, 43.7], [7.4, 43.7]]), 0, {})])
    with pytest.raises(RoadsError, match="node ids"):
        build_network([RoadFeature("d", ok.coords_lonlat, 0, {}, (1, 2, 3))])


def test_geojson_round_trip_through_to_geojson() -> None:
    net = build_network(monaco_roads())
    doc = orjson.loads(orjson.dumps(net.to_geojson()))
    assert len(doc["features"]) == len(net.segments)
    props = doc["features"][0]["properties"]
    assert set(props) == {"segment_id", "road_id", "length_m", "oneway", "name", "highway"}
    again = build_network(roads_from_geojson(doc))  # the Feature ids are the segment ids
    assert sum(s.length_m for s in again.segments) == pytest.approx(net.length_m.sum(), rel=1e-9)
    # Segments joined only at their ends are not split again.
    assert {s.road_id for s in again.segments} == {s.segment_id for s in net.segments}


# --------------------------------------------------------------------------- geometry
def test_points_and_headings_along_segments() -> None:
    # Due east and due north from the same point, far off the projection centre so that grid
    # north and true north differ.
    doc = collection(
        line_feature("east", [[7.40, 43.70], [7.45, 43.70]]),
        line_feature("north", [[7.60, 43.70], [7.60, 43.75]]),
    )
    net = build_network(roads_from_geojson(doc))
    east = net.index_of("east:0")
    north = net.index_of("north:0")
    d = np.array([-5.0, 0.0, 1000.0, 1e9])
    x, _y = net.xy_at(east, d)
    np.testing.assert_allclose(x[[0, -1]], net.segments[east].xy_m[[0, -1], 0])
    lon, lat = net.lonlat_at(east, d)
    np.testing.assert_allclose(lon[[0, 3]], [7.40, 7.45], atol=1e-12)
    _, _, dist = GEOD.inv(7.40, 43.70, lon[2], lat[2])
    assert dist == pytest.approx(1000.0, abs=0.01)
    # True azimuth of a parallel is 90 deg only at its start; the geodesic azimuth along a
    # 4 km line changes by 0.034 deg, far below the 0.08 deg grid/true difference here.
    fwd_az, _, _ = GEOD.inv(7.40, 43.70, 7.45, 43.70)
    assert net.heading_at(east, 0.0) == pytest.approx(fwd_az % 360, abs=0.02)
    hn = net.heading_at(north, np.array([0.0, 2000.0]))
    np.testing.assert_allclose(np.mod(hn + 180, 360) - 180, 0.0, atol=1e-3)
    # Vectorised over segments: one index per distance.
    xs, _ys = net.xy_at(np.array([east, north]), np.array([0.0, 0.0]))
    np.testing.assert_allclose(xs, [net.segments[east].xy_m[0, 0], net.segments[north].xy_m[0, 0]])


def test_tree_indexes_segments_in_metres() -> None:
    net = build_network(monaco_roads())
    seg = net.segments[10]
    x, y = net.xy_at(10, seg.length_m / 2)
    import shapely

    hits = net.tree.query(shapely.points(x + 3.0, y), predicate="dwithin", distance=5.0)
    assert 10 in hits.tolist()
    assert net.tree.geometries[10].length == pytest.approx(seg.length_m)


def test_local_projection_round_trip_and_scale() -> None:
    proj = LocalProjection(7.42, 43.73)
    lon = np.array([7.42, 7.70, 7.14, 7.42])
    lat = np.array([43.73, 43.73, 43.90, 43.50])
    x, y = proj.to_xy(lon, lat)
    assert abs(x[0]) < 1e-6 and abs(y[0]) < 1e-6
    back = proj.to_lonlat(x, y)
    np.testing.assert_allclose(back[0], lon, atol=1e-10)
    np.testing.assert_allclose(back[1], lat, atol=1e-10)
    # 20 km east of the centre the plane's scale error is below 1e-5 (documented bound).
    lon_e = 7.42 + 20_000 / (111_320 * np.cos(np.radians(43.73)))
    xa, ya = proj.to_xy(np.array([lon_e, lon_e]), np.array([43.73, 43.74]))
    _, _, geod_m = GEOD.inv(lon_e, 43.73, lon_e, 43.74)
    assert np.hypot(xa[1] - xa[0], ya[1] - ya[0]) / geod_m - 1 < 1e-5
    with pytest.raises(GeodesyError, match="latitude"):
        LocalProjection(7.0, 95.0)


def test_turn_graph_turns_oneway_and_dead_end_u_turns() -> None:
    # "a" east into a junction J; "b" north from J to a dead end; "c" east from J, one-way
    # against its geometry (so only drivable west, towards J).
    doc = collection(
        line_feature("a", [[7.40, 43.70], [7.41, 43.70]]),
        line_feature("b", [[7.41, 43.70], [7.41, 43.71]]),
        line_feature("c", [[7.41, 43.70], [7.42, 43.70]], oneway=-1),
    )
    net = build_network(roads_from_geojson(doc))
    tg = net.turn_graph
    a, b, c = (net.index_of(f"{r}:0") for r in "abc")
    state = {(s, d): int(tg.state(s, d)) for s in (a, b, c) for d in (1, -1)}
    assert not tg.allowed[state[(c, 1)]] and tg.allowed[state[(c, -1)]]

    def turns(s: int, d: int) -> set[tuple[int, int]]:
        st = state[(s, d)]
        nxt = tg.matrix.indices[tg.matrix.indptr[st] : tg.matrix.indptr[st + 1]]
        segs, dirs = tg.segment_direction(nxt)
        return set(zip(segs.tolist(), dirs.tolist(), strict=True))

    assert turns(a, 1) == {(b, 1)}  # not into c against its one-way, no U-turn at J
    assert turns(c, -1) == {(b, 1), (a, -1)}
    assert turns(b, 1) == {(b, -1)}  # U-turn at the dead end
    assert turns(b, -1) == {(a, -1)}
    assert turns(a, -1) == {(a, 1)}  # a's west end is a dead end too
    # Turn weights are the length of the segment being left.
    st = state[(a, 1)]
    assert tg.matrix[st, state[(b, 1)]] == pytest.approx(net.length_m[a])
    # Unit tangents along the geometry.
    ex, ey = net.direction_xy_at(a, 10.0)
    nx, ny = net.direction_xy_at(b, 10.0)
    assert ex == pytest.approx(1.0, abs=1e-3) and abs(ey) < 1e-3
    assert ny == pytest.approx(1.0, abs=1e-3) and abs(nx) < 2e-3
