"""What web maps read besides the tiles: the TileJSON, a MapLibre style and its sprite.

The style is the one the map page draws (app/api/static/map.js): the road network in grey as
the offline basemap, the published segments coloured by their mean grade on a diverging ramp
(`GRADE_RAMP_PCT`, the legend's breaks), a grey line where a published segment has no known
grade, and arrows in the geometry's direction (the direction the grade is measured in).
URLs are absolute, built from the `base_url` the router passes in.
"""

from __future__ import annotations

import math
import struct
import zlib
from typing import Any

import numpy as np

from app.store import tiles as store_tiles
from app.store.segments import BBox

TILEJSON_MAX_ZOOM = 16  # clients overzoom past it: deeper tiles add nothing at road scale
SOURCE = "roadgrade"
# Diverging ramp (ColorBrewer RdBu, reversed): blue downhill, light grey flat, red uphill;
# (grade in percent, colour). The page's legend draws the same stops.
GRADE_RAMP_PCT = (
    (-10.0, "#2166ac"),
    (-5.0, "#67a9cf"),
    (-1.5, "#d1e5f0"),
    (0.0, "#ececec"),
    (1.5, "#fddbc7"),
    (5.0, "#ef8a62"),
    (10.0, "#b2182b"),
)
NO_GRADE_COLOUR = "#969696"
ROAD_COLOUR = "#b4b9bf"
BACKGROUND_COLOUR = "#eef0f2"
ARROW_ICON = "arrow"
SEGMENT_FIELDS = {
    "segment_id": "String: the segment's id",
    "grade_deg": "Number: mean grade, degrees, positive uphill along the geometry",
    "grade_pct": "Number: the same in percent (100 * rise / run)",
    "max_grade_deg": "Number: steepest bin of the profile, degrees (signed)",
    "n_trips": "Number: trips behind the estimate",
    "n_devices": "Number: distinct devices behind the estimate",
    "length_m": "Number: length of the segment, metres",
}


def _center_zoom(bounds: BBox) -> float:
    """The zoom at which `bounds` fills about one 512-pixel view (at most 16)."""
    span_deg = max(bounds.max_lon - bounds.min_lon, bounds.max_lat - bounds.min_lat, 1e-6)
    return float(min(max(math.floor(math.log2(360.0 / span_deg)) + 1, 0), TILEJSON_MAX_ZOOM))


def view_of(bounds: BBox | None) -> list[float]:
    """[lon, lat, zoom] that frames `bounds` (the whole world when None)."""
    if bounds is None:
        return [0.0, 0.0, 1.0]
    return [
        (bounds.min_lon + bounds.max_lon) / 2,
        (bounds.min_lat + bounds.max_lat) / 2,
        _center_zoom(bounds),
    ]


def tilejson(base_url: str, bounds: BBox | None) -> dict[str, Any]:
    """TileJSON 3.0.0 of `/v1/tiles/{z}/{x}/{y}.mvt`; `bounds` are the road network's."""
    center = view_of(bounds)
    if bounds is None:
        bounds = BBox(-180.0, -85.0511, 180.0, 85.0511)
    layer = {"minzoom": 0, "maxzoom": TILEJSON_MAX_ZOOM}
    return {
        "tilejson": "3.0.0",
        "name": "roadgrade",
        "description": "Road grades from crowd-sourced smartphone traces: the road network "
        f"(layer '{store_tiles.ROADS_LAYER}') and its published segments (layer "
        f"'{store_tiles.LAYER}').",
        "version": "1.0.0",
        "attribution": "roadgrade",
        "scheme": "xyz",
        "tiles": [f"{base_url}/v1/tiles/{{z}}/{{x}}/{{y}}.mvt"],
        "minzoom": 0,
        "maxzoom": TILEJSON_MAX_ZOOM,
        "bounds": [bounds.min_lon, bounds.min_lat, bounds.max_lon, bounds.max_lat],
        "center": center,
        "vector_layers": [
            {
                "id": store_tiles.ROADS_LAYER,
                "description": "Every segment of the road network (no estimate data)",
                "fields": {},
                **layer,
            },
            {
                "id": store_tiles.LAYER,
                "description": "Segments with a published grade (k-anonymous)",
                "fields": SEGMENT_FIELDS,
                **layer,
            },
        ],
    }


def _line_width(base_px: float) -> list[Any]:
    """A line width growing with the zoom: `base_px` at z14."""
    return [
        "interpolate",
        ["exponential", 1.6],
        ["zoom"],
        8,
        base_px * 0.3,
        14,
        base_px,
        18,
        base_px * 3,
    ]


def grade_colour() -> list[Any]:
    """MapLibre expression: the ramp's colour of ``grade_pct``, grey without one."""
    ramp: list[Any] = ["interpolate", ["linear"], ["get", "grade_pct"]]
    for pct, colour in GRADE_RAMP_PCT:
        ramp += [pct, colour]
    return ["case", ["has", "grade_pct"], ramp, NO_GRADE_COLOUR]


def style(
    base_url: str, basemap_style_url: str | None, published: BBox | None = None
) -> dict[str, Any]:
    """The MapLibre style (version 8) of the grades, from this service alone; its initial
    view frames the `published` segments."""
    source = store_tiles.LAYER
    lon, lat, zoom = view_of(published)
    return {
        "version": 8,
        "name": "roadgrade",
        "center": [lon, lat],
        "zoom": zoom,
        "metadata": {
            "roadgrade:grade_ramp_pct": [list(stop) for stop in GRADE_RAMP_PCT],
            "roadgrade:no_grade_colour": NO_GRADE_COLOUR,
            # a style to draw under these layers (ROADGRADE_MAP_BASEMAP_STYLE_URL), or None
            "roadgrade:basemap_style_url": basemap_style_url,
            # [west, south, east, north] of the published segments (None without any)
            "roadgrade:published_bounds": None
            if published is None
            else [published.min_lon, published.min_lat, published.max_lon, published.max_lat],
        },
        "sources": {SOURCE: {"type": "vector", "url": f"{base_url}/v1/tiles.json"}},
        "sprite": f"{base_url}/v1/sprites/{ARROW_ICON}",
        "layers": [
            {
                "id": "background",
                "type": "background",
                "paint": {"background-color": BACKGROUND_COLOUR},
            },
            {
                "id": "roads",
                "type": "line",
                "source": SOURCE,
                "source-layer": store_tiles.ROADS_LAYER,
                "layout": {"line-cap": "round", "line-join": "round"},
                "paint": {"line-color": ROAD_COLOUR, "line-width": _line_width(4)},
            },
            {
                "id": "segments-casing",
                "type": "line",
                "source": SOURCE,
                "source-layer": source,
                "layout": {"line-cap": "round", "line-join": "round"},
                "paint": {"line-color": "rgba(40,40,40,0.55)", "line-width": _line_width(8)},
            },
            {
                "id": "segments",
                "type": "line",
                "source": SOURCE,
                "source-layer": source,
                "layout": {"line-cap": "round", "line-join": "round"},
                "paint": {"line-color": grade_colour(), "line-width": _line_width(6)},
            },
            {
                "id": "segments-highlight",
                "type": "line",
                "source": SOURCE,
                "source-layer": source,
                "filter": ["in", ["get", "segment_id"], ["literal", []]],
                "layout": {"line-cap": "round", "line-join": "round"},
                "paint": {
                    "line-color": "#111111",
                    "line-width": _line_width(3),
                    "line-gap-width": _line_width(6),
                },
            },
            {
                "id": "segments-arrows",
                "type": "symbol",
                "source": SOURCE,
                "source-layer": source,
                "minzoom": 14,
                "layout": {
                    "symbol-placement": "line",
                    "symbol-spacing": 90,
                    "icon-image": ARROW_ICON,
                    "icon-allow-overlap": True,
                    "icon-ignore-placement": True,
                    "icon-rotation-alignment": "map",
                },
            },
        ],
    }


# --- sprite ----------------------------------------------------------------------------------


def _png(rgba: np.ndarray) -> bytes:
    """An RGBA uint8 image (h, w, 4) as PNG bytes (no filter, zlib)."""
    h, w, _ = rgba.shape
    rows = b"".join(b"\x00" + rgba[i].tobytes() for i in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    header = struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(rows, 9))
        + chunk(b"IEND", b"")
    )


def _arrow(size_px: int) -> np.ndarray:
    """A dark arrowhead pointing to +x (the line's direction once placed along it), with a
    light rim so that it shows on every colour of the ramp."""
    c = (np.arange(size_px) + 0.5) / size_px  # pixel centres, 0..1
    x, y = np.meshgrid(c, c)
    tip, back, half = 0.85, 0.2, 0.32
    inside = (x >= back) & (x <= tip) & (np.abs(y - 0.5) <= half * (tip - x) / (tip - back))
    rim_w = 1.5 / size_px
    rim = (
        (x >= back - rim_w)
        & (x <= tip + 2 * rim_w)
        & (np.abs(y - 0.5) <= half * (tip + 2 * rim_w - x) / (tip - back) + rim_w)
    )
    img = np.zeros((size_px, size_px, 4), dtype=np.uint8)
    img[rim] = (255, 255, 255, 230)
    img[inside] = (20, 20, 20, 255)
    return img


def sprite(pixel_ratio: int) -> tuple[dict[str, Any], bytes]:
    """(index JSON, PNG) of the style's sprite at 1x or 2x: the one icon `ARROW_ICON`."""
    size = 14 * pixel_ratio
    index = {ARROW_ICON: {"x": 0, "y": 0, "width": size, "height": size, "pixelRatio": pixel_ratio}}
    return index, _png(_arrow(size))
