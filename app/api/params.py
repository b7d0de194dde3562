"""Query parameters several routes share, declared once as `Annotated` dependencies."""

from __future__ import annotations

import math
from typing import Annotated, Any, ClassVar

from fastapi import Depends, Query, Request
from fastapi.exceptions import RequestValidationError
from pydantic import Field, TypeAdapter, ValidationError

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


async def _download_bbox(
    bbox: Annotated[str | None, Query(description=f"{BBOX_FORMAT}; default: everything")] = None,
) -> BBox:
    # A download streams, so it is not held to the area cap of /v1/segments.
    return WORLD if bbox is None else parse_bbox(bbox, max_area_deg2=math.inf)


_BOOL: TypeAdapter[bool] = TypeAdapter(bool)
_PAGE_SIZE: TypeAdapter[int] = TypeAdapter(Annotated[int, Field(ge=1)])


class PageQuery:
    """The query of a page of segments (`GET /v1/segments`), read from the request by hand.

    FastAPI solving the same declared parameters (the bbox as a dependency, then profile,
    limit and cursor) was a sixth of the CPU of a page served from memory; this reads them
    with the same pydantic validators in the same order and fails the same way: a missing
    bbox and every badly typed parameter together in one 422 of FastAPI's format, or a bad
    bbox value alone (`parse_bbox`). `OPENAPI` documents them as FastAPI did.
    """

    OPENAPI: ClassVar[dict[str, Any]] = {
        "parameters": [
            {
                "description": "Include each segment's full profile",
                "in": "query",
                "name": "profile",
                "required": False,
                "schema": {
                    "default": False,
                    "description": "Include each segment's full profile",
                    "title": "Profile",
                    "type": "boolean",
                },
            },
            {
                "description": "Page size",
                "in": "query",
                "name": "limit",
                "required": False,
                "schema": {
                    "anyOf": [{"minimum": 1, "type": "integer"}, {"type": "null"}],
                    "description": "Page size",
                    "title": "Limit",
                },
            },
            {
                "description": "next_cursor of the previous page",
                "in": "query",
                "name": "cursor",
                "required": False,
                "schema": {
                    "anyOf": [{"type": "string"}, {"type": "null"}],
                    "description": "next_cursor of the previous page",
                    "title": "Cursor",
                },
            },
            {
                "description": BBOX_FORMAT,
                "in": "query",
                "name": "bbox",
                "required": True,
                "schema": {"description": BBOX_FORMAT, "title": "Bbox", "type": "string"},
            },
        ]
    }

    __slots__ = ("bbox", "cursor", "limit", "profile")

    def __init__(self, request: Request, max_area_deg2: float) -> None:
        query = request.query_params
        errors: list[dict[str, Any]] = []
        raw_bbox = query.get("bbox")
        if raw_bbox is None:
            errors.append(
                {
                    "type": "missing",
                    "loc": ("query", "bbox"),
                    "msg": "Field required",
                    "input": None,
                }
            )
            self.bbox = BBox(0.0, 0.0, 0.0, 0.0)
        else:
            self.bbox = parse_bbox(raw_bbox, max_area_deg2)
        self.profile: bool = _validated(query.get("profile"), "profile", _BOOL, errors, False)
        self.limit: int | None = _validated(query.get("limit"), "limit", _PAGE_SIZE, errors, None)
        self.cursor: str | None = query.get("cursor")
        if errors:
            raise RequestValidationError(errors)


def _validated(
    raw: str | None,
    name: str,
    adapter: TypeAdapter[Any],
    errors: list[dict[str, Any]],
    default: Any,
) -> Any:
    if raw is None:
        return default
    try:
        return adapter.validate_python(raw)
    except ValidationError as exc:
        for e in exc.errors(include_url=False):
            error: dict[str, Any] = {
                "type": e["type"],
                "loc": ("query", name),
                "msg": e["msg"],
                "input": raw,
            }
            if "ctx" in e:
                error["ctx"] = e["ctx"]
            errors.append(error)
        return default


"""The required bbox of a page of segments, within ROADGRADE_MAX_BBOX_DEG2."""
DownloadBBoxDep = Annotated[BBox, Depends(_download_bbox)]
"""The optional bbox of a download (default: the whole world), of any area."""
