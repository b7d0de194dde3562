"""OGC API - Features at /ogc through real HTTP, on SQLite and on PostGIS, read by our own
checks and by GDAL's OAPIF driver (Debian's gdal-bin: `ogrinfo`, `ogr2ogr`), a client nobody
here wrote.

The grid world (conftest.grid_world): 24 segments, one below k (must never show), one with no
known grade; every other has a constant grade, so each property has a known value.
"""

from __future__ import annotations

import math
import os
import shutil
import sqlite3
import subprocess
from pathlib import Path
from typing import Any

import pytest
import shapely

from .conftest import GridWorld

PROPERTIES = {
    "segment_id",
    "road_id",
    "length_m",
    "mean_grade_deg",
    "mean_grade_pct",
    "max_grade_deg",
    "max_grade_pct",
    "n_trips",
    "n_devices",
    "coverage",
    "spread_median_deg",
    "updated_at",
}


def gdal_tool(name: str) -> str:
    """The path of a GDAL command line tool; a failure when CI=true and it is missing."""
    path = shutil.which(name)
    if path is None:
        msg = f"{name} not found (apt-get install gdal-bin)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg, pytrace=False)
        pytest.skip(msg)
    return path


def run(*args: str) -> str:
    done = subprocess.run(args, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, (args, done.stdout[-2000:], done.stderr[-2000:])
    return done.stdout


def links(doc: dict[str, Any]) -> dict[str, dict[str, str]]:
    return {link["rel"]: link for link in doc["links"]}


def test_landing_conformance_and_collections_link_to_each_other(grid_world: GridWorld) -> None:
    srv, _, _ = grid_world
    with srv.client() as c:
        landing = c.get("/ogc/")
        assert landing.status_code == 200
        assert landing.headers["content-type"].startswith("application/json")
        rel = links(landing.json())
        assert rel["self"]["href"] == f"{srv.url}/ogc/"
        assert rel["service-desc"]["type"] == "application/vnd.oai.openapi+json;version=3.0"
        assert c.get(rel["service-desc"]["href"]).json()["paths"]["/ogc/collections"]
        assert c.get("/ogc").json() == landing.json()
        conf = c.get(rel["conformance"]["href"]).json()["conformsTo"]
        assert "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/core" in conf
        assert "http://www.opengis.net/spec/ogcapi-features-1/1.0/conf/geojson" in conf
        cols = c.get(rel["data"]["href"]).json()
        assert [col["id"] for col in cols["collections"]] == ["segments"]
        col = c.get("/ogc/collections/segments").json()
        assert col == cols["collections"][0]
        assert col["itemType"] == "feature"
        # the extent of the published segments: the 4 x 4 grid at 7.400..7.403, 43.700..43.703
        (bbox,) = col["extent"]["spatial"]["bbox"]
        assert bbox == pytest.approx([7.400, 43.700, 7.403, 43.703])
        assert links(col)["items"]["type"] == "application/geo+json"
        assert c.get("/ogc/collections/trips").status_code == 404
        assert c.get("/ogc/collections/trips/items").status_code == 404


def test_items_page_with_counts_and_next_links_and_hide_what_is_not_published(
    grid_world: GridWorld,
) -> None:
    srv, grades, hidden = grid_world
    published = set(grades) - {hidden}
    seen: list[str] = []
    url: str | None = f"{srv.url}/ogc/collections/segments/items?limit=5"
    pages = 0
    with srv.client() as c:
        while url is not None:
            r = c.get(url)
            assert r.status_code == 200
            assert r.headers["content-type"].startswith("application/geo+json")
            page = r.json()
            assert page["type"] == "FeatureCollection"
            # counted on the first page; the cursor pages of the next links leave it out
            assert page.get("numberMatched", len(published)) == len(published)
            assert ("numberMatched" in page) == (pages == 0)
            assert page["numberReturned"] == len(page["features"]) <= 5
            for f in page["features"]:
                props = f["properties"]
                assert f["id"] == props["segment_id"]
                assert set(props) == PROPERTIES  # no device, trip, or per-trip time
                grade = grades[f["id"]]
                if grade is None:
                    assert props["mean_grade_deg"] is None and props["max_grade_deg"] is None
                    continue
                assert props["mean_grade_deg"] == pytest.approx(grade, abs=1e-3)
                assert props["max_grade_deg"] == pytest.approx(grade, abs=1e-3)
                assert props["mean_grade_pct"] == pytest.approx(
                    100 * math.tan(math.radians(grade)), abs=0.01
                )
                assert props["n_trips"] == 5 and props["n_devices"] == 4
                assert props["spread_median_deg"] == pytest.approx(0.3, abs=1e-3)
            seen.extend(f["id"] for f in page["features"])
            url = links(page).get("next", {}).get("href")
            pages += 1
        assert pages == math.ceil(len(published) / 5)
        assert seen == sorted(published)  # every published one once, in id order
        # offset straight, prev link back
        page = c.get("/ogc/collections/segments/items", params={"limit": 5, "offset": 5}).json()
        assert [f["id"] for f in page["features"]] == seen[5:10]
        prev = c.get(links(page)["prev"]["href"]).json()
        assert [f["id"] for f in prev["features"]] == seen[:5]
        past = c.get("/ogc/collections/segments/items", params={"offset": 1000}).json()
        assert past["numberReturned"] == 0 and "next" not in links(past)
        # one item, its profile by default; an unpublished one does not exist
        one = c.get(f"/ogc/collections/segments/items/{seen[3]}")
        assert one.status_code == 200
        assert one.headers["content-type"].startswith("application/geo+json")
        prof = one.json()["properties"]["profile"]
        assert prof["step_m"] == 1.0 and len(prof["grade_deg"]) == len(prof["spread_deg"])
        assert c.get(f"/ogc/collections/segments/items/{hidden}").status_code == 404
        assert c.get("/ogc/collections/segments/items/nope").status_code == 404
        with_profile = c.get("/ogc/collections/segments/items?limit=2&profile=true").json()
        assert all("profile" in f["properties"] for f in with_profile["features"])
        assert "profile=true" in links(with_profile)["next"]["href"]


def test_items_filter_by_bbox_and_refuse_a_bad_one_with_400(grid_world: GridWorld) -> None:
    srv, _, hidden = grid_world
    box = (7.3995, 43.6995, 7.4035, 43.7004)
    with srv.client() as c:
        everything = c.get("/ogc/collections/segments/items").json()["features"]
        shape = shapely.box(*box)
        inside = {
            f["id"]
            for f in everything
            if shapely.intersects(shapely.LineString(f["geometry"]["coordinates"]), shape)
        }
        assert 0 < len(inside) < len(everything)
        page = c.get(
            "/ogc/collections/segments/items", params={"bbox": ",".join(map(str, box)), "limit": 3}
        ).json()
        assert page["numberMatched"] == len(inside)
        got = [f["id"] for f in page["features"]]
        nxt = links(page)["next"]["href"]
        assert "bbox=" in nxt
        while nxt:
            more = c.get(nxt).json()
            got.extend(f["id"] for f in more["features"])
            nxt = links(more).get("next", {}).get("href")
        assert set(got) == inside and hidden not in got
        for bad in ("1,2,3", "a,b,c,d", "10,0,5,1"):
            r = c.get("/ogc/collections/segments/items", params={"bbox": bad})
            assert r.status_code == 400, bad


def test_gdal_lists_the_collection_and_copies_every_published_segment(
    grid_world: GridWorld, tmp_path: Path
) -> None:
    ogrinfo, ogr2ogr = gdal_tool("ogrinfo"), gdal_tool("ogr2ogr")
    srv, grades, hidden = grid_world
    published = set(grades) - {hidden}
    env_url = f"OAPIF:{srv.url}/ogc"

    summary = run(ogrinfo, "-ro", "-al", "-so", env_url)
    assert "Layer name: segments" in summary
    assert f"Feature Count: {len(published)}" in summary
    assert "Geometry: Line String" in summary
    for field, kind in (
        ("segment_id", "String"),
        ("mean_grade_deg", "Real"),
        ("max_grade_pct", "Real"),
        ("n_trips", "Integer"),
        ("n_devices", "Integer"),
        ("updated_at", "DateTime"),
    ):
        assert f"{field}: {kind}" in summary, (field, summary)

    out = tmp_path / "segments.gpkg"
    run(ogr2ogr, "-f", "GPKG", str(out), env_url, "segments")
    with sqlite3.connect(out) as gpkg:
        rows = gpkg.execute("SELECT segment_id, mean_grade_deg, n_devices FROM segments").fetchall()
    assert {r[0] for r in rows} == published and len(rows) == len(published)
    for seg_id, mean_deg, n_devices in rows:
        grade = grades[seg_id]
        assert n_devices == 4
        if grade is None:
            assert mean_deg is None
        else:
            assert mean_deg == pytest.approx(grade, abs=1e-3)
    assert f"Feature Count: {len(published)}" in run(ogrinfo, "-ro", "-al", "-so", str(out))
