"""The map page at `/` in a real headless Chromium (Debian's, driven by Playwright), against a
live server holding the simulator's 'small' world uploaded through the real upload path.

The page (MapLibre GL JS, WebGL from SwiftShader) must load the style and the vector tiles,
paint every checked segment in its ramp colour (read back from a screenshot), show a tooltip on
hover and the grade and elevation profiles on click, keep the view in the address, zoom back to
the data, search a bbox and show the operator view, without a single request leaving the
service. Screenshots are saved to test-artifacts/.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from app.api.routers.map import STATIC_DIR

from .conftest import OPERATOR_TOKEN, LiveServer, World

pytestmark = pytest.mark.timeout(120)

CHROMIUM = Path(os.environ.get("ROADGRADE_CHROMIUM", "/usr/bin/chromium"))
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"
# as in the machine notes: no sandbox as root and no background traffic to Google; WebGL from
# SwiftShader, Chromium's software renderer (no GPU here)
CHROMIUM_ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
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
    srv.import_roads(small_world.roads_bytes)
    with srv.operator as op:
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


def ramp_colour(ramp: list[list[Any]], pct: float) -> np.ndarray:
    """The style's ramp colour of a grade in percent (linear between its stops, RGB)."""
    stops = np.array([p for p, _ in ramp], dtype=float)
    rgb = np.array([[int(c[i : i + 2], 16) for i in (1, 3, 5)] for _, c in ramp], dtype=float)
    return np.array([np.interp(pct, stops, rgb[:, k]) for k in range(3)])


def along(coords: list[list[float]], fraction: float) -> tuple[float, float]:
    """The lon/lat at `fraction` of a line's vertex-to-vertex length (degrees are fine here)."""
    pts = np.asarray(coords, dtype=float)
    steps = np.hypot(*np.diff(pts, axis=0).T)
    target = fraction * steps.sum()
    k = int(np.searchsorted(np.cumsum(steps), target))
    k = min(k, len(steps) - 1)
    f = (target - steps[:k].sum()) / steps[k] if steps[k] > 0 else 0.0
    lon, lat = pts[k] + f * (pts[k + 1] - pts[k])
    return float(lon), float(lat)


def on_canvas(page: Any, coords: list[list[float]]) -> dict[str, float]:
    """A point of the line on the page where the map's canvas, not the legend or a button,
    is what the mouse would hit (the middle of the line when it is free)."""
    for fraction in (0.5, 0.4, 0.6, 0.3, 0.7, 0.2, 0.8):
        point: dict[str, float] = page.evaluate(
            "([lon, lat]) => window.roadgradeMap.screenPointOf(lon, lat)",
            list(along(coords, fraction)),
        )
        hit = page.evaluate(
            "([x, y]) => document.elementFromPoint(x, y)?.classList.contains('maplibregl-canvas')",
            [point["x"], point["y"]],
        )
        if hit:
            return point
    raise AssertionError("the line is hidden behind the page's controls")


def hash_zoom(url: str) -> float:
    """The zoom of a map page URL's ``#zoom/lat/lon`` hash (NaN without one)."""
    _, _, fragment = url.partition("#")
    try:
        return float(fragment.split("/")[0])
    except ValueError:
        return math.nan


def screenshot_rgb(page: Any, path: Path) -> np.ndarray:
    """A screenshot of the page saved to `path`, as an (h, w, 3) RGB array."""
    from PIL import Image

    page.screenshot(path=str(path))
    return np.asarray(Image.open(path).convert("RGB"), dtype=float)


@pytest.mark.browser
def test_map_page_renders_the_tiles_and_shows_a_profile_on_click(
    published: tuple[LiveServer, list[dict[str, Any]]],
) -> None:
    from playwright.sync_api import sync_playwright

    executable = chromium_or_skip()
    srv, features = published
    ARTIFACTS.mkdir(exist_ok=True)
    with srv.client() as c:
        style = c.get("/v1/style.json").json()
    ramp = style["metadata"]["roadgrade:grade_ramp_pct"]
    graded = [f for f in features if f["properties"]["mean_grade_pct"] is not None]
    assert graded, "no published segment has a grade"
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
            # selectors, not JS predicates: polling one needs eval, which the page's CSP refuses
            page.wait_for_selector("body[data-loaded='true']", state="attached", timeout=60_000)
            page.wait_for_selector("body[data-first-tile-ms]", state="attached", timeout=5_000)
            assert page.evaluate("() => window.roadgradeMap.map.isStyleLoaded()")
            assert any("/v1/tiles/" in u and u.endswith(".mvt") for u in requests)
            assert not any("/v1/segments.geojson" in u for u in requests)  # tiles, not a dump
            legend = page.inner_text("#legend-ticks")
            assert "+10%" in legend and "+5.7°" in legend and "-2.9°" in legend

            # the WebGL canvas shows each longest graded segment in its ramp colour
            shot = screenshot_rgb(page, ARTIFACTS / "map-tiles.png")
            checked = 0
            for f in sorted(graded, key=lambda f: -f["properties"]["length_m"])[:6]:
                want = ramp_colour(ramp, f["properties"]["mean_grade_pct"])
                best = math.inf
                for fraction in np.linspace(0.15, 0.85, 15):
                    pt = page.evaluate(
                        "([lon, lat]) => window.roadgradeMap.screenPointOf(lon, lat)",
                        list(along(f["geometry"]["coordinates"], float(fraction))),
                    )
                    x, y = round(pt["x"]), round(pt["y"])
                    if 0 <= x < shot.shape[1] and 0 <= y < shot.shape[0]:
                        patch = shot[max(y - 1, 0) : y + 2, max(x - 1, 0) : x + 2].reshape(-1, 3)
                        best = min(best, float(np.min(np.linalg.norm(patch - want, axis=1))))
                assert best < 20, (f["properties"]["segment_id"], want, best)
                checked += 1
            assert checked >= min(3, len(graded))
            background = np.array([0xEE, 0xF0, 0xF2], dtype=float)
            painted = np.linalg.norm(shot - background, axis=2) > 30
            assert painted.mean() > 0.002  # lines, not an empty canvas

            # hover: a tooltip with the grade; click: the profile panel
            target = max(graded, key=lambda f: f["properties"]["length_m"])
            seg_id = target["properties"]["segment_id"]
            point = on_canvas(page, target["geometry"]["coordinates"])
            page.mouse.move(point["x"], point["y"])
            tip = page.wait_for_selector(".maplibregl-popup.tooltip", timeout=10_000)
            assert tip is not None
            tip_text = tip.inner_text()
            assert seg_id in tip_text and "%" in tip_text and "trips" in tip_text
            page.mouse.click(point["x"], point["y"])
            page.wait_for_selector("#profile-panel:not([hidden])", timeout=10_000)
            assert page.get_attribute("#profile-panel", "data-segment-id") == seg_id
            facts = page.inner_text("#profile-facts").replace("\t", "\n")
            props = target["properties"]
            assert f"n_trips\n{props['n_trips']}" in facts
            assert f"n_devices\n{props['n_devices']}" in facts
            for plot in ("#grade-plot", "#elevation-plot"):
                d = page.get_attribute(f"{plot} path.line", "d")
                assert d is not None and d.count("L") > 10, plot
            assert page.locator("#grade-plot polygon.band").count() >= 1  # the spread band
            page.screenshot(path=str(ARTIFACTS / "map-profile.png"), full_page=True)

            # the address keeps the view; the zoom-to-data button brings the data back
            page.click("#zoom-in")
            zoom = float(page.evaluate("() => window.roadgradeMap.map.getZoom()"))
            # MapLibre writes #zoom/lat/lon a moment later (throttled): wait on the URL itself,
            # with a predicate evaluated here in Python (no eval in the page)
            page.wait_for_url(lambda url: abs(hash_zoom(url) - zoom) < 0.011, timeout=10_000)
            page.reload(wait_until="load")
            page.wait_for_selector("body[data-loaded='true']", state="attached", timeout=60_000)
            again = float(page.evaluate("() => window.roadgradeMap.map.getZoom()"))
            assert again == pytest.approx(zoom, abs=0.01)
            page.evaluate("() => { window.roadgradeMap.map.jumpTo({center: [0, 0], zoom: 3}); }")
            page.click("#zoom-fit")
            page.wait_for_selector("body[data-zoomed-to-data='1']", state="attached")
            center = page.evaluate("() => window.roadgradeMap.map.getCenter().toArray()")
            lons = [c[0] for f in features for c in f["geometry"]["coordinates"]]
            lats = [c[1] for f in features for c in f["geometry"]["coordinates"]]
            assert min(lons) <= center[0] <= max(lons) and min(lats) <= center[1] <= max(lats)

            # bbox search through the public listing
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
    assert not outside, outside  # nothing but the service itself: no CDN, no other tiles
    assert any(u.endswith("/static/maplibre-gl.mjs") for u in requests)


def test_the_page_and_its_files_are_served_and_refer_to_nothing_outside(server: LiveServer) -> None:
    with server.client() as c:
        page = c.get("/")
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
        assert "default-src 'self'" in page.headers["content-security-policy"]
        for name, media in (
            ("map.js", "text/javascript"),
            ("map.css", "text/css"),
            ("maplibre-gl.mjs", "text/javascript"),
            ("maplibre-gl-worker.mjs", "text/javascript"),
            ("maplibre-gl.css", "text/css"),
            ("maplibre-gl-LICENSE.txt", "text/plain"),
        ):
            r = c.get(f"/static/{name}")
            assert r.status_code == 200 and r.headers["content-type"].startswith(media)
        for bad in ("nope.js", "..%2Fapp%2Fsettings.py", ".hidden.js", "index.html%00.js"):
            assert c.get(f"/static/{bad}").status_code == 404, bad
        assert c.get("/docs").status_code == 200  # the API documentation stays where it was
    # no URL of another host in any file of the page (the SVG namespace is a name, not a fetch);
    # MapLibre's own files name hosts in comments and code paths the page never takes: that no
    # request leaves the service is what the browser test checks
    for path in STATIC_DIR.iterdir():
        if path.name.startswith("maplibre-gl"):
            continue
        text = path.read_text()
        urls = set(re.findall(r"(?:https?:)?//[a-z0-9.-]+\.[a-z]{2,}", text, flags=re.I))
        assert urls <= {"http://www.w3.org"}, (path.name, urls)


def test_a_basemap_style_url_is_named_in_the_style_and_allowed_by_the_csp(
    server_factory: Callable[..., LiveServer], sqlite_url: str
) -> None:
    basemap = "https://tiles.example.org/styles/streets/style.json"
    srv = server_factory(sqlite_url, map_basemap_style_url=basemap)
    with srv.client() as c:
        csp = c.get("/").headers["content-security-policy"]
        style = c.get("/v1/style.json").json()
    assert style["metadata"]["roadgrade:basemap_style_url"] == basemap
    directives = dict(d.strip().split(" ", 1) for d in csp.split(";"))
    assert "https://tiles.example.org" in directives["connect-src"].split()
    assert "https://tiles.example.org" in directives["img-src"].split()
    assert directives["script-src"] == "'self'"  # never code from the basemap's host
    with pytest.raises(ValueError, match="http"):
        server_factory(sqlite_url, map_basemap_style_url="file:///etc/passwd")
