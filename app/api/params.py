"""Query parameters several routes share, declared once as `Annotated` dependencies."""

from __future__ import annotations

import math
from typing import Annotated

from fastapi import Depends, Query

from app.api.deps import SettingsDep
from app.api.errors import InvalidParameterError
from app.processing.exports import WORLD
from app.store.segments import BBox

BBOX_FORMAT = "minlon,minlat,maxlon,maxlat (WGS84 degrees)"


def parse_bbox(raw: str, max_area_deg2: float) -> BBox:
    """A bbox query value, or a 422 naming ``query.bbox`` with what is wrong."""
    parts = raw.split(",")
    loc: list[str | int] = ["query", "bbox"]
    if len(parts) != 4:
        raise InvalidParameterError(loc, "bbox must be minlon,minlat,maxlon,maxlat")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise InvalidParameterError(loc, "bbox values must be numbers") from None
    if not all(math.isfinite(v) for v in vals):
        raise InvalidParameterError(loc, "bbox values must be finite")
    box = BBox(*vals)
    if not (-180 <= box.min_lon <= box.max_lon <= 180 and -90 <= box.min_lat <= box.max_lat <= 90):
        raise InvalidParameterError(
            loc, "bbox must satisfy -180 <= minlon <= maxlon <= 180, -90 <= minlat <= maxlat <= 90"
        )
    if box.area_deg2 > max_area_deg2:
        raise InvalidParameterError(
            loc, f"bbox covers {box.area_deg2:.4g} square degrees; at most {max_area_deg2:g}"
        )
    return box


async def _page_bbox(
    settings: SettingsDep, bbox: Annotated[str, Query(description=BBOX_FORMAT)]
) -> BBox:
    return parse_bbox(bbox, settings.api.max_bbox_deg2)


async def _download_bbox(
    bbox: Annotated[str | None, Query(description=f"{BBOX_FORMAT}; default: everything")] = None,
) -> BBox:
    # A download streams, so it is not held to the area cap of /v1/segments.
    return WORLD if bbox is None else parse_bbox(bbox, max_area_deg2=math.inf)


BBoxDep = Annotated[BBox, Depends(_page_bbox)]
"""The required bbox of a page of segments, within ROADGRADE_MAX_BBOX_DEG2."""
DownloadBBoxDep = Annotated[BBox, Depends(_download_bbox)]
"""The optional bbox of a download (default: the whole world), of any area."""
