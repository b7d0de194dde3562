"""Exports through real HTTP, on SQLite and on PostGIS: GeoJSON and CSV downloads, OSM incline
tags, vector tiles (PostGIS ST_AsMVT; mapbox_vector_tile on SQLite), decoded and checked.

Estimates are written with the store's `save_estimate`, with a constant grade per segment, so
every exported number has a known value.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Callable

import mapbox_vector_tile
import numpy as np
import pytest
import shapely

from app.store import Database
from app.store import segments as store_segments

from .conftest import GridWorld, LiveServer
from .helpers import import_grid, publish_constant_grades

FEATURE_PROPERTIES = {
    "segment_id",
    "road_id",
    "length_m",
    "n_trips",
    "n_devices",
    "n_sources",
    "coverage",
    "method",
    "algorithm_version",
    "updated_at",
    "mean_grade_deg",
    "mean_grade_pct",
    "osm_incline",
}
MVT_PROPERTIES = {
    "segment_id",
    "grade_deg",
    "grade_pct",
    "max_grade_deg",
    "n_trips",
    "n_devices",
    "length_m",
}


def expected_incline(grade_deg: float) -> str:
    return f"{round(100 * math.tan(math.radians(grade_deg)), 1):g}%"


def test_geojson_export_streams_every_published_segment_with_its_profile(
    grid_world: GridWorld,
) -> None:
    srv, grades, hidden = grid_world
    with srv.client() as c:
        r = c.get("/v1/segments.geojson")
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("application/geo+json")
    assert r.headers.get("transfer-encoding") == "chunked"  # streamed, not buffered
    fc = r.json()
    assert fc["type"] == "FeatureCollection"
    got = {f["properties"]["segment_id"]: f for f in fc["features"]}
    assert set(got) == set(grades) - {hidden}
    for seg_id, f in got.items():
        assert f["geometry"]["type"] == "LineString" and len(f["geometry"]["coordinates"]) >= 2
        props = f["properties"]
        # nothing beyond the published aggregate: no device, trip or per-trip time
        assert set(props) == FEATURE_PROPERTIES | {"profile"}
        prof = props["profile"]
        assert prof["step_m"] == 1.0 and prof["grade_deg"][0] is None
        assert len(prof["grade_deg"]) == math.ceil(props["length_m"])
        grade = grades[seg_id]
        if grade is None:
            assert props["osm_incline"] is None and props["mean_grade_deg"] is None
            continue
        assert prof["grade_deg"][1] == pytest.approx(grade, abs=1e-3)
        assert props["mean_grade_deg"] == pytest.approx(grade, abs=1e-3)
        assert props["mean_grade_pct"] == pytest.approx(
            100 * math.tan(math.radians(grade)), abs=0.01
        )
        assert props["osm_incline"] == expected_incline(grade)


def test_geojson_export_filters_by_bbox_and_leaves_profiles_out_on_request(
    grid_world: GridWorld,
) -> None:
    srv, grades, hidden = grid_world
    # the grid's southmost street (lat 43.700) and the vertical streets' first pieces
    box = (7.3995, 43.6995, 7.4035, 43.7004)
    with srv.client() as c:
        r = c.get(
            "/v1/segments.geojson", params={"bbox": ",".join(map(str, box)), "profile": False}
        )
        assert r.status_code == 200
        feats = r.json()["features"]
        assert all("profile" not in f["properties"] for f in feats)
        assert all(set(f["properties"]) == FEATURE_PROPERTIES for f in feats)
        shape = shapely.box(*box)
        inside = {
            f["properties"]["segment_id"]
            for f in c.get("/v1/segments.geojson").json()["features"]
            if shapely.intersects(shapely.LineString(f["geometry"]["coordinates"]), shape)
        }
        assert {f["properties"]["segment_id"] for f in feats} == inside
        assert 0 < len(inside) < len(grades) - 1
        assert hidden not in inside  # unpublished, although its line is in the box
        assert c.get("/v1/segments.geojson", params={"bbox": "1,2,3"}).status_code == 422


def test_csv_export_has_one_row_per_profile_point(
    grid_world: GridWorld,
) -> None:
    srv, grades, hidden = grid_world
    with srv.client() as c:
        r = c.get("/v1/segments.csv")
        lengths = {
            f["properties"]["segment_id"]: f["properties"]["length_m"]
            for f in c.get("/v1/segments.geojson?profile=false").json()["features"]
        }
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.reader(io.StringIO(r.text)))
    assert rows[0] == [
        "segment_id",
        "distance_m",
        "grade_deg",
        "grade_pct",
        "spread_deg",
        "n_trips",
    ]
    by_segment: dict[str, list[list[str]]] = {}
    for row in rows[1:]:
        by_segment.setdefault(row[0], []).append(row)
    assert set(by_segment) == set(grades) - {hidden}
    for seg_id, seg_rows in by_segment.items():
        assert len(seg_rows) == math.ceil(lengths[seg_id])
        assert [float(r[1]) for r in seg_rows] == [float(i) for i in range(len(seg_rows))]
        assert seg_rows[0][2] == seg_rows[0][3] == ""  # the unknown first bin
        assert all(r[5] == "5" for r in seg_rows)
        grade = grades[seg_id]
        if grade is None:
            assert all(r[2] == "" for r in seg_rows)
            continue
        deg, pct, spread = (float(v) for v in seg_rows[-1][2:5])
        assert deg == pytest.approx(grade, abs=1e-3)
        assert pct == pytest.approx(100 * math.tan(math.radians(grade)), abs=0.01)
        assert spread == pytest.approx(0.3, abs=1e-3)


OSM_WAY = """<?xml version="1.0" encoding="UTF-8"?>
<osm version="0.6" generator="test">
  <node id="1" lat="43.7300" lon="7.4200"/>
  <node id="2" lat="43.7310" lon="7.4205"/>
  <node id="3" lat="43.7320" lon="7.4210"/>
  <node id="4" lat="43.7330" lon="7.4212"/>
  <way id="4242">
    <nd ref="1"/><nd ref="2"/><nd ref="3"/><nd ref="4"/>
    <tag k="highway" v="residential"/>
  </way>
</osm>
"""


def test_osm_tags_give_the_incline_in_the_ways_direction(
    server_factory: Callable[..., LiveServer], db_url: str
) -> None:
    srv = server_factory(db_url, min_devices=3)
    with srv.operator as op:
        r = op.post(
            "/v1/admin/roads",
            content=OSM_WAY.encode(),
            headers={"Content-Type": "application/osm+xml"},
        )
        assert r.status_code == 201, r.text
    publish_constant_grades(db_url, {"w4242:0": 3.0}, hidden=set())
    with srv.client() as c:
        feat = c.get("/v1/segments/w4242:0").json()
        # the segment keeps the way's node order, so "forward" is the way's direction
        coords = feat["geometry"]["coordinates"]
        assert coords[0] == pytest.approx([7.42, 43.73]) and coords[-1][1] > coords[0][1]
        r = c.get("/v1/segments/w4242:0/osm")
        assert r.status_code == 200
        osm = r.json()
        assert osm["osm_way_id"] == 4242 and osm["way_vertices"] == [0, 3]
        assert osm["direction"] == "forward"
        assert osm["tags"] == {"incline": "5.2%", "source:incline": "roadgrade"}
        assert osm["mean_grade_deg"] == pytest.approx(3.0, abs=1e-3)
        assert c.get("/v1/segments/w4242:9/osm").status_code == 404
    publish_constant_grades(db_url, {"w4242:0": -3.0}, hidden=set())
    with srv.client() as c:
        assert c.get("/v1/segments/w4242:0/osm").json()["tags"]["incline"] == "-5.2%"
    publish_constant_grades(db_url, {"w4242:0": 3.0}, hidden={"w4242:0"})
    with srv.client() as c:
        assert c.get("/v1/segments/w4242:0/osm").status_code == 404  # not published


def lonlat_to_tile(lon: float, lat: float, z: int) -> tuple[float, float]:
    """Fractional XYZ tile coordinates of a point."""
    n = 2**z
    la = math.radians(lat)
    return (lon + 180) / 360 * n, (1 - math.log(math.tan(la) + 1 / math.cos(la)) / math.pi) / 2 * n


def test_vector_tile_holds_the_published_segments_where_they_are(
    grid_world: GridWorld,
) -> None:
    srv, grades, hidden = grid_world
    z = 14
    fx, fy = lonlat_to_tile(7.4015, 43.7015, z)
    x, y = int(fx), int(fy)
    with srv.client() as c:
        r = c.get(f"/v1/tiles/{z}/{x}/{y}.mvt")
        geo = {
            f["properties"]["segment_id"]: f["geometry"]["coordinates"]
            for f in c.get("/v1/segments.geojson?profile=false").json()["features"]
        }
    db = Database(srv.settings.store.resolved_database_url)
    with db.unit_of_work(write=False) as s:
        row = store_segments.get(s, hidden)
        assert row is not None
        hidden_coords = shapely.get_coordinates(row.geom).tolist()
    db.dispose()
    assert r.status_code == 200
    assert r.headers["content-type"] == "application/vnd.mapbox-vector-tile"
    tile = mapbox_vector_tile.decode(r.content, default_options={"y_coord_down": True})
    layer = tile["segments"]
    assert layer["extent"] == 4096
    feats = {f["properties"]["segment_id"]: f for f in layer["features"]}
    assert set(feats) == set(grades) - {hidden}
    # the roads layer: the line of the unpublished segment (the basemap under the published
    # ones), without any data
    (road,) = tile["roads"]["features"]
    assert road["properties"] == {}
    hidden_line = [lonlat_to_tile(*p, z) for p in hidden_coords]
    want = [[(tx - x) * 4096, (ty - y) * 4096] for tx, ty in hidden_line]
    np.testing.assert_allclose(road["geometry"]["coordinates"], want, atol=1.0)
    for seg_id, f in feats.items():
        props = f["properties"]
        grade = grades[seg_id]
        if grade is None:
            assert set(props) == MVT_PROPERTIES - {"grade_deg", "grade_pct", "max_grade_deg"}
        else:
            assert set(props) == MVT_PROPERTIES
            assert props["grade_deg"] == pytest.approx(grade, abs=1e-3)
            assert props["max_grade_deg"] == pytest.approx(grade, abs=1e-3)
            assert props["grade_pct"] == pytest.approx(
                100 * math.tan(math.radians(grade)), abs=0.01
            )
        assert props["n_trips"] == 5 and props["n_devices"] == 4
        assert f["geometry"]["type"] == "LineString"
        # every vertex where the segment is, in tile units (y down), to the rounding
        got = np.asarray(f["geometry"]["coordinates"], dtype=float)
        lonlat = geo[seg_id]
        want = np.array(
            [
                [(tx - x) * 4096, (ty - y) * 4096]
                for tx, ty in (lonlat_to_tile(*p, z) for p in lonlat)
            ]
        )
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, atol=1.0)


def test_vector_tile_elsewhere_is_empty_and_impossible_tiles_are_400(
    grid_world: GridWorld,
) -> None:
    srv, _, _ = grid_world
    with srv.client() as c:
        r = c.get("/v1/tiles/14/0/0.mvt")
        assert r.status_code == 200 and r.content == b""
        assert r.headers["content-type"] == "application/vnd.mapbox-vector-tile"
        # a lower zoom tile still holds the 300 m grid (about 30 tile units wide at z10)...
        fx, fy = lonlat_to_tile(7.4015, 43.7015, 10)
        low = c.get(f"/v1/tiles/10/{int(fx)}/{int(fy)}.mvt")
        assert len(mapbox_vector_tile.decode(low.content)["segments"]["features"]) == 23
        # ...but at z3 (1.2 km per tile unit) every line shrinks to a point and is left out
        fx, fy = lonlat_to_tile(7.4015, 43.7015, 3)
        assert c.get(f"/v1/tiles/3/{int(fx)}/{int(fy)}.mvt").content == b""
        for path in ("25/0/0", "3/8/0", "3/0/8", "3/-1/0", "-1/0/0", "0/1/0"):
            assert c.get(f"/v1/tiles/{path}.mvt").status_code == 400, path
        assert c.get("/v1/tiles/3/a/0.mvt").status_code == 422


def test_tiles_carry_an_etag_and_cache_control_and_answer_304(grid_world: GridWorld) -> None:
    srv, _, _ = grid_world
    fx, fy = lonlat_to_tile(7.4015, 43.7015, 15)
    path = f"/v1/tiles/15/{int(fx)}/{int(fy)}.mvt"
    with srv.client() as c:
        first = c.get(path)
        etag = first.headers["etag"]
        assert etag.startswith('"') and first.headers["cache-control"] == "public, max-age=60"
        assert c.get(path).headers["etag"] == etag  # the same tile, the same tag
        again = c.get(path, headers={"If-None-Match": etag})
        assert again.status_code == 304 and again.content == b"" and again.headers["etag"] == etag
        assert c.get(path, headers={"If-None-Match": '"other"'}).status_code == 200
        for doc in ("/v1/tiles.json", "/v1/style.json"):
            r = c.get(doc)
            assert r.status_code == 200 and "etag" in r.headers
            assert c.get(doc, headers={"If-None-Match": r.headers["etag"]}).status_code == 304


def test_tilejson_describes_the_tiles_and_the_style_draws_the_ramp(grid_world: GridWorld) -> None:
    srv, _, _ = grid_world
    with srv.client() as c:
        tj = c.get("/v1/tiles.json").json()
        style = c.get("/v1/style.json").json()
        assert tj["tilejson"] == "3.0.0" and tj["scheme"] == "xyz"
        assert tj["tiles"] == [f"{srv.url}/v1/tiles/{{z}}/{{x}}/{{y}}.mvt"]
        assert 0 == tj["minzoom"] < tj["maxzoom"] <= 22
        assert tj["bounds"] == pytest.approx([7.400, 43.700, 7.403, 43.703])
        lon, lat, zoom = tj["center"]
        assert (lon, lat) == pytest.approx((7.4015, 43.7015)) and 12 <= zoom <= 16
        layers = {layer["id"]: layer for layer in tj["vector_layers"]}
        assert set(layers) == {"segments", "roads"}
        assert set(layers["segments"]["fields"]) == MVT_PROPERTIES
        # the tile at the center holds what the TileJSON says
        fx, fy = lonlat_to_tile(lon, lat, int(zoom))
        tile = mapbox_vector_tile.decode(
            c.get(tj["tiles"][0].format(z=int(zoom), x=int(fx), y=int(fy))).content
        )
        assert set(tile) == set(layers)

        assert style["version"] == 8
        assert style["sources"]["roadgrade"] == {
            "type": "vector",
            "url": f"{srv.url}/v1/tiles.json",
        }
        by_id = {layer["id"]: layer for layer in style["layers"]}
        assert by_id["roads"]["source-layer"] == "roads"
        colour = by_id["segments"]["paint"]["line-color"]
        # grey where a published segment has no grade, else the ramp over grade_pct
        assert colour[0] == "case" and colour[1] == ["has", "grade_pct"]
        ramp = colour[2]
        assert ramp[:3] == ["interpolate", ["linear"], ["get", "grade_pct"]]
        breaks = ramp[3::2]
        assert breaks == sorted(breaks) and breaks[0] == -10 and breaks[-1] == 10 and 0 in breaks
        assert [list(stop) for stop in zip(breaks, ramp[4::2], strict=True)] == style["metadata"][
            "roadgrade:grade_ramp_pct"
        ]
        arrows = by_id["segments-arrows"]["layout"]
        assert arrows["symbol-placement"] == "line" and arrows["icon-image"] == "arrow"
        index = c.get(style["sprite"] + ".json").json()
        png = c.get(style["sprite"] + ".png")
        assert png.headers["content-type"] == "image/png" and png.content[:4] == b"\x89PNG"
        assert index["arrow"]["width"] == 14 and index["arrow"]["pixelRatio"] == 1
        assert c.get(style["sprite"] + "@2x.json").json()["arrow"]["pixelRatio"] == 2
        assert c.get("/v1/sprites/nope.png").status_code == 404
        # every URL of the style and the TileJSON is on this service: no other host
        urls = re.findall(r"https?://[^\"]+", str(style) + str(tj))
        assert urls and all(u.startswith(srv.url) for u in urls), urls


def test_a_low_zoom_tile_keeps_to_its_feature_cap_longest_first(
    server_factory: Callable[..., LiveServer], db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from app.store import tiles as store_tiles

    srv = server_factory(db_url, min_devices=3)
    ids = import_grid(srv, 6)
    publish_constant_grades(db_url, dict.fromkeys(ids, 1.0), hidden=set(ids[:10]))
    budget = store_tiles.TileBudget(max_features=5, simplify_units=4.0)
    monkeypatch.setattr(store_tiles, "tile_budget", lambda z: budget)
    fx, fy = lonlat_to_tile(7.4025, 43.7025, 12)
    with srv.client() as c:
        tile = mapbox_vector_tile.decode(c.get(f"/v1/tiles/12/{int(fx)}/{int(fy)}.mvt").content)
    assert len(tile["segments"]["features"]) == 5 and len(tile["roads"]["features"]) == 5
    kept = [f["properties"]["length_m"] for f in tile["segments"]["features"]]
    with srv.client() as c:
        lengths = sorted(
            (f["properties"]["length_m"] for f in c.get("/v1/segments.geojson").json()["features"]),
            reverse=True,
        )
    assert sorted(kept, reverse=True) == pytest.approx(lengths[:5], abs=0.1)
    # straight lines stay straight lines: simplification keeps their two ends
    assert all(len(f["geometry"]["coordinates"]) == 2 for f in tile["segments"]["features"])


def test_tile_budgets_shrink_toward_low_zooms() -> None:
    from app.store.tiles import tile_budget

    budgets = [tile_budget(z) for z in range(0, 23)]
    caps = [b.max_features for b in budgets]
    tolerances = [b.simplify_units for b in budgets]
    assert caps == sorted(caps) and caps[0] < caps[-1]
    assert tolerances == sorted(tolerances, reverse=True) and tolerances[-1] == 0
