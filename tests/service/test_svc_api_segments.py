"""Public reads through real HTTP, on SQLite and on PostGIS.

Estimates are written with the store's own `save_estimate` (the aggregation's output type), so
these tests check the read path: GeoJSON shape, paging, bbox rules, k-anonymity, /v1/grade.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from app.estimation.products import SegmentEstimate

from .conftest import LiveServer
from .helpers import grid_roads, metre_estimate, save_estimates


def ramp_estimate(segment_id: str, length_m: float) -> SegmentEstimate:
    """Grade rising 0 -> 4 degrees along the geometry, unknown in the first metre."""
    n = int(np.ceil(length_m))
    ramp = np.linspace(0.0, 4.0, n)
    anchors = np.linspace(0, 4, max(n // 2, 1))
    weights = {"a": 0.5, "b": 0.5}
    return metre_estimate(
        segment_id,
        length_m,
        ramp,
        anchors,
        spread_deg=0.2,
        n_obs=4,
        counts=(4, 4, 4),
        source_weights=weights,
    )


@pytest.fixture
def world(server_factory: Callable[..., LiveServer], db_url: str) -> tuple[LiveServer, list[str]]:
    srv = server_factory(db_url, min_devices=3, max_bbox_deg2=0.01, max_page_size=5)
    srv.import_roads(grid_roads(4))
    ids = save_estimates(
        db_url, lambda k, seg_id, length_m: (ramp_estimate(seg_id, length_m), 2 if k == 0 else 3)
    )
    return srv, ids


def test_segment_feature_has_the_contract_shape(world: tuple[LiveServer, list[str]]) -> None:
    srv, ids = world
    with srv.client() as c:
        r = c.get(f"/v1/segments/{ids[1]}")
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("application/geo+json")
        f = r.json()
        assert f["type"] == "Feature" and f["geometry"]["type"] == "LineString"
        p = f["properties"]
        assert p["segment_id"] == ids[1] and p["n_trips"] == 4 and p["n_devices"] == 3
        assert p["length_m"] > 50 and p["updated_at"].endswith("Z")
        prof = p["profile"]
        assert prof["step_m"] == 1.0 and prof["grade_deg"][0] is None
        assert prof["grade_deg"][-1] == pytest.approx(4.0)
        assert len(prof["spread_deg"]) == len(prof["grade_deg"]) == len(prof["n_obs"])
        # k-anonymity: two devices are not enough to publish
        assert c.get(f"/v1/segments/{ids[0]}").status_code == 404
        assert c.get("/v1/segments/unknown:0").status_code == 404


def test_bbox_listing_pages_without_profiles(world: tuple[LiveServer, list[str]]) -> None:
    srv, ids = world
    bbox = "7.3995,43.6995,7.4035,43.7035"
    with srv.client() as c:
        seen: list[str] = []
        url = f"/v1/segments?bbox={bbox}&limit=5"
        while url:
            page = c.get(url).json()
            assert page["type"] == "FeatureCollection"
            assert page["numberReturned"] == len(page["features"]) <= 5
            assert all("profile" not in f["properties"] for f in page["features"])
            seen += [f["properties"]["segment_id"] for f in page["features"]]
            nxt = [link["href"] for link in page["links"] if link["rel"] == "next"]
            url = nxt[0] if nxt else ""
        assert seen == sorted(ids[1:])
        with_profile = c.get(f"/v1/segments?bbox={bbox}&profile=true&limit=2").json()
        assert all("grade_deg" in f["properties"]["profile"] for f in with_profile["features"])


@pytest.mark.parametrize(
    "query",
    [
        "bbox=1,2,3",
        "bbox=a,b,c,d",
        "bbox=7.41,43.70,7.40,43.71",
        "bbox=0,0,1,1",  # above the 0.01 square degree cap of this server
        "bbox=nan,0,0,0",
        "bbox=7.40,43.70,7.41,43.71&limit=6",
        "bbox=7.40,43.70,7.41,43.71&limit=0",
        "bbox=7.40,43.70,7.41,43.71&cursor=%%%",
        "",
    ],
)
def test_bad_listing_queries_are_422(world: tuple[LiveServer, list[str]], query: str) -> None:
    srv, _ = world
    with srv.client() as c:
        r = c.get(f"/v1/segments?{query}")
        assert r.status_code == 422, r.text


def test_grade_at_point_follows_the_direction_of_travel(
    world: tuple[LiveServer, list[str]],
) -> None:
    srv, _ = world
    # On the westmost north-south street (col0, lon 7.40), between its 2nd and 3rd vertex.
    lat, lon = 43.7015, 7.40002
    with srv.client() as c:
        north = c.get(f"/v1/grade?lat={lat}&lon={lon}&bearing=2").json()
        south = c.get(f"/v1/grade?lat={lat}&lon={lon}&bearing=181").json()
        assert north["segment_id"] == south["segment_id"]
        assert north["segment_id"].startswith("col0")
        assert north["direction"] == "forward" and south["direction"] == "backward"
        assert north["grade_deg"] == pytest.approx(-south["grade_deg"])
        assert north["grade_deg"] == pytest.approx(2.0, abs=0.2)  # halfway up the ramp
        assert north["distance_to_segment_m"] < 3
        # travelling east at that point: the north-south street is not the road being driven
        east = c.get(f"/v1/grade?lat={lat}&lon={lon}&bearing=90")
        assert east.status_code == 404
        assert c.get("/v1/grade?lat=10&lon=10").status_code == 404
        assert c.get("/v1/grade?lat=100&lon=10").status_code == 422
        assert c.get("/v1/grade?lat=43.7&lon=7.4&bearing=400").status_code == 422
