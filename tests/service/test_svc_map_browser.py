"""The map page at `/` in a real headless Chromium (Debian's, driven by Playwright), against a
live server holding the simulator's 'small' world uploaded through the real upload path.

The page must load, draw every published segment, pan and zoom, show a segment's grade and
elevation profiles on click, search a bbox and show the operator view, without a single
request leaving the service. A screenshot is saved to test-artifacts/.
"""

from __future__ import annotations

import os
import re
import shutil
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from app.api.routers.map import STATIC_DIR

from .conftest import OPERATOR_TOKEN, LiveServer, World

pytestmark = pytest.mark.timeout(120)

CHROMIUM = Path(os.environ.get("ROADGRADE_CHROMIUM", "/usr/bin/chromium"))
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"
# as in the machine notes: no sandbox as root, no GPU, and no background traffic to Google
CHROMIUM_ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
]


def chromium_or_skip() -> Path:
    if CHROMIUM.exists() or shutil.which(str(CHROMIUM)):
        return CHROMIUM
    msg = f"{CHROMIUM} not found (apt-get install chromium chromium-driver)"
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(msg, pytrace=False)
    pytest.skip(msg)


@pytest.fixture
def published(
    server_factory: Callable[..., LiveServer], sqlite_url: str, small_world: World
) -> Iterator[tuple[LiveServer, list[dict[str, Any]]]]:
    """The small world's fleet uploaded over HTTP, processed and aggregated (2 phones, k=2)."""
    srv = server_factory(
        sqlite_url,
        worker="inprocess",
        dem=small_world.dem_path,
        min_devices=2,
        aggregation_interval_s=3600,
    )
    with srv.operator as op:
        r = op.post(
            "/v1/admin/roads",
            content=small_world.roads_bytes,
            headers={"Content-Type": "application/geo+json"},
        )
        assert r.status_code == 201
        tokens = {
            phone: op.post("/v1/admin/devices", json={"label": phone}).json()["token"]
            for phone in sorted(set(small_world.device_of.values()))
        }
        for path in small_world.trip_paths:
            phone = small_world.device_of[path.name.split(".")[0]]
            r = httpx.post(
                f"{srv.url}/v1/trips",
                content=path.read_bytes(),
                headers={
                    "Authorization": f"Bearer {tokens[phone]}",
                    "Content-Type": "application/json",
                    "Content-Encoding": "gzip",
                },
                timeout=60,
            )
            assert r.status_code == 202, r.text
        deadline = time.monotonic() + 90
        while (counts := op.get("/v1/admin/stats").json()["trips"])["processed"] + counts[
            "rejected"
        ] < len(small_world.trip_paths):
            assert time.monotonic() < deadline, counts
            time.sleep(0.3)
        job = op.post("/v1/admin/aggregations").json()
        while op.get(f"/v1/admin/aggregations/{job['job_id']}").json()["status"] in (
            "queued",
            "running",
        ):
            assert time.monotonic() < deadline
            time.sleep(0.2)
    with srv.client() as c:
        features = c.get("/v1/segments.geojson?profile=false").json()["features"]
    assert features, "the small world published no segment"
    yield srv, features


@pytest.mark.browser
def test_map_page_draws_the_segments_and_shows_a_profile_on_click(
    published: tuple[LiveServer, list[dict[str, Any]]],
) -> None:
    from playwright.sync_api import sync_playwright

    executable = chromium_or_skip()
    srv, features = published
    ARTIFACTS.mkdir(exist_ok=True)
    requests: list[str] = []
    errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(executable), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 850})
            page.on("request", lambda req: requests.append(req.url))
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.on("console", lambda msg: errors.append(msg.text) if msg.type == "error" else None)
            page.goto(f"{srv.url}/", wait_until="load")
            # a selector, not a JS predicate: polling one needs eval, which the page's CSP refuses
            page.wait_for_selector("body[data-loaded='true']", state="attached", timeout=20_000)
            drawn = int(page.evaluate("document.body.dataset.segmentsDrawn"))
            assert drawn == len(features)
            legend = page.inner_text("#legend-ticks")
            assert "+10%" in legend and "+5.7°" in legend and "-2.9°" in legend

            # click the longest segment, where the page says it is drawn
            target = max(features, key=lambda f: f["properties"]["length_m"])
            seg_id = target["properties"]["segment_id"]
            point = page.evaluate("id => window.roadgradeMap.screenPointOf(id)", seg_id)
            page.mouse.click(point["x"], point["y"])
            page.wait_for_selector("#profile-panel:not([hidden])", timeout=10_000)
            assert page.get_attribute("#profile-panel", "data-segment-id") == seg_id
            facts = page.inner_text("#profile-facts")
            props = target["properties"]
            assert f"n_trips\n{props['n_trips']}" in facts.replace("\t", "\n")
            assert f"n_devices\n{props['n_devices']}" in facts.replace("\t", "\n")
            for plot in ("#grade-plot", "#elevation-plot"):
                d = page.get_attribute(f"{plot} path.line", "d")
                assert d is not None and d.count("L") > 10, plot
            page.screenshot(path=str(ARTIFACTS / "map-profile.png"), full_page=True)

            # zoom with the button and pan by dragging: the segment moves on the screen
            before = page.evaluate("id => window.roadgradeMap.screenPointOf(id)", seg_id)
            page.click("#zoom-in")
            zoomed = page.evaluate("id => window.roadgradeMap.screenPointOf(id)", seg_id)
            assert zoomed != before
            box = page.locator("#map").bounding_box()
            assert box is not None
            x0, y0 = box["x"] + 40, box["y"] + box["height"] - 120
            page.mouse.move(x0, y0)
            page.mouse.down()
            page.mouse.move(x0 + 60, y0 - 30, steps=5)
            page.mouse.up()
            panned = page.evaluate("id => window.roadgradeMap.screenPointOf(id)", seg_id)
            assert panned["x"] == pytest.approx(zoomed["x"] + 60, abs=1.5)
            assert panned["y"] == pytest.approx(zoomed["y"] - 30, abs=1.5)
            page.mouse.wheel(0, 400)

            # bbox search through the public listing
            coords = [c for f in features for c in f["geometry"]["coordinates"]]
            lons, lats = [c[0] for c in coords], [c[1] for c in coords]
            bbox = f"{min(lons):.5f},{min(lats):.5f},{max(lons):.5f},{max(lats):.5f}"
            page.fill("#bbox-input", bbox)
            page.click("#bbox-form button")
            page.wait_for_selector("#search-results:not([hidden])", timeout=10_000)
            assert page.locator("#search-list li").count() == len(features)

            # the operator view, with the operator token
            page.fill("#operator-token", OPERATOR_TOKEN)
            page.click("#operator-form button")
            page.wait_for_selector("#operator-panel:not([hidden])", timeout=10_000)
            assert page.locator("#trips-table tbody tr").count() == 4
            assert page.locator("#jobs-table tbody tr").count() == 1
            assert "succeeded" in page.inner_text("#jobs-table")
            page.locator("#operator-panel").scroll_into_view_if_needed()
            page.screenshot(path=str(ARTIFACTS / "map-operator.png"), full_page=True)
        finally:
            browser.close()
    assert not errors, errors
    outside = [u for u in requests if not u.startswith(srv.url)]
    assert not outside, outside  # nothing but the service itself: no CDN, no tiles
    assert any(u.endswith("/static/map.js") for u in requests)


def test_the_page_and_its_files_are_served_and_refer_to_nothing_outside(server: LiveServer) -> None:
    with server.client() as c:
        page = c.get("/")
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
        assert "default-src 'self'" in page.headers["content-security-policy"]
        for name, media in (("map.js", "text/javascript"), ("map.css", "text/css")):
            r = c.get(f"/static/{name}")
            assert r.status_code == 200 and r.headers["content-type"].startswith(media)
        for bad in ("nope.js", "..%2Fapp%2Fsettings.py", ".hidden.js", "index.html%00.js"):
            assert c.get(f"/static/{bad}").status_code == 404, bad
        assert c.get("/docs").status_code == 200  # the API documentation stays where it was
    # no URL of another host in any file of the page (the SVG namespace is a name, not a fetch)
    for path in STATIC_DIR.iterdir():
        text = path.read_text()
        urls = set(re.findall(r"(?:https?:)?//[a-z0-9.-]+\.[a-z]{2,}", text, flags=re.I))
        assert urls <= {"http://www.w3.org"}, (path.name, urls)
