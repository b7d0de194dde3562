"""`PageQuery` (the query of `GET /v1/segments`, read by hand) against FastAPI solving the
same declared parameters, as the route did before: the same values, and for bad input the
same status and the same error body, parameter by parameter."""

from __future__ import annotations

from typing import Annotated

import pytest
from fastapi import Depends, FastAPI, Query, Request
from fastapi.testclient import TestClient

from app.api import errors
from app.api.params import BBOX_FORMAT, PageQuery, parse_bbox
from app.store.segments import BBox

MAX_AREA_DEG2 = 0.5
GOOD = "bbox=7.40,43.70,7.41,43.71"
QUERIES = [
    "",
    "bbox=",
    "bbox=1,2,3",
    "bbox=a,b,c,d",
    "bbox=0,0,1,1",  # above the cap
    "bbox=nan,0,0,0",
    GOOD,
    f"{GOOD}&limit=0",
    f"{GOOD}&limit=x",
    f"{GOOD}&limit=1.5",
    f"{GOOD}&limit=3.0",
    f"{GOOD}&limit=%201%20",
    f"{GOOD}&limit=+3",
    f"{GOOD}&limit=1_0",
    f"{GOOD}&limit=",
    f"{GOOD}&limit=2&limit=x",
    f"{GOOD}&limit=x&limit=2",
    f"{GOOD}&profile=maybe",
    f"{GOOD}&profile=YES",
    f"{GOOD}&profile=0",
    f"{GOOD}&profile=off",
    f"{GOOD}&profile=",
    f"{GOOD}&cursor=",
    f"{GOOD}&cursor=YQ&profile=true&limit=5",
    "limit=0&profile=x",
    "limit=0&profile=x&bbox=1,2,3",
    "bbox=1,2,3&bbox=7.40,43.70,7.41,43.71",
    f"{GOOD}&unknown=1",
]


async def _page_bbox(bbox: Annotated[str, Query(description=BBOX_FORMAT)]) -> BBox:
    return parse_bbox(bbox, MAX_AREA_DEG2)


PageBBox = Annotated[BBox, Depends(_page_bbox)]


def _reference() -> FastAPI:
    """The route's parameters as FastAPI solved them before `PageQuery`."""
    app = FastAPI()
    errors.install(app)

    @app.get("/v1/segments")
    async def listing(
        bbox: PageBBox,
        profile: Annotated[bool, Query()] = False,
        limit: Annotated[int | None, Query(ge=1)] = None,
        cursor: Annotated[str | None, Query()] = None,
    ) -> dict:
        return {"bbox": repr(bbox), "profile": profile, "limit": limit, "cursor": cursor}

    return app


def _ours() -> FastAPI:
    app = FastAPI()
    errors.install(app)

    @app.get("/v1/segments")
    async def listing(request: Request) -> dict:
        q = PageQuery(request, MAX_AREA_DEG2)
        return {"bbox": repr(q.bbox), "profile": q.profile, "limit": q.limit, "cursor": q.cursor}

    return app


@pytest.fixture(scope="module")
def clients():
    with TestClient(_reference()) as ref, TestClient(_ours()) as ours:
        yield ref, ours


@pytest.mark.parametrize("query", QUERIES)
def test_page_query_reads_and_refuses_as_fastapi_did(clients, query: str) -> None:
    ref, ours = clients
    expected = ref.get(f"/v1/segments?{query}")
    got = ours.get(f"/v1/segments?{query}")
    assert (got.status_code, got.json()) == (expected.status_code, expected.json())
