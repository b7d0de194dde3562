"""JSON rendering with orjson (profiles are long float arrays)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import orjson
from fastapi import Request
from fastapi.responses import Response

from app.store.features import JSON_OPTIONS, JoinedPage, etag_of


class FastJSONResponse(Response):
    media_type = "application/json"

    def render(self, content: Any) -> bytes:
        return orjson.dumps(content, option=JSON_OPTIONS)


class GeoJSONResponse(FastJSONResponse):
    media_type = "application/geo+json"


def feature_collection_bytes(features: Sequence[bytes], **members: Any) -> bytes:
    """`{"type": "FeatureCollection", "features": [...], **members}` from serialised Features:
    the bytes `GeoJSONResponse` would render for the same objects."""
    return _collection(features, _members_tail(members))


def _members_tail(members: dict[str, Any]) -> bytes:
    tail = orjson.dumps(members, option=JSON_OPTIONS) if members else b"{}"
    return b"," + tail[1:] if members else b"}"


def _collection(features: Sequence[bytes], tail: bytes) -> bytes:
    return b'{"type":"FeatureCollection","features":[' + b",".join(features) + b"]" + tail


def feature_collection(page: JoinedPage, **members: Any) -> tuple[bytes, str]:
    """`feature_collection_bytes` of the page's Features, and a strong ETag of those bytes
    built from the Features' own ETags and the other members (a hash over a few hundred
    bytes instead of the whole page): the body is a function of exactly these parts."""
    tail = _members_tail(members)
    body = b'{"type":"FeatureCollection","features":[' + page.bodies + b"]" + tail
    return body, etag_of(page.etags.encode("ascii") + b"\n" + tail)


def request_url_key(request: Request) -> tuple[object, ...]:
    """What `str(request.url)` is built from (scheme, server, Host header, root path, path,
    query string), read from the ASGI scope without building the URL: two requests with the
    same key have the same URL."""
    scope = request.scope
    host = None
    for name, value in scope["headers"]:
        if name == b"host":
            host = value
            break
    return (
        scope.get("scheme"),
        scope.get("server"),
        host,
        scope.get("root_path", ""),
        scope["path"],
        scope.get("query_string", b""),
    )


def _matches(if_none_match: str, etag: str) -> bool:
    # RFC 9110 13.1.2: If-None-Match compares weakly, and "*" matches any current entity
    if if_none_match.strip() == "*":
        return True
    return any(tag.strip().removeprefix("W/") == etag for tag in if_none_match.split(","))


def conditional_response(
    request: Request, body: bytes, etag: str, *, media_type: str, max_age_s: int
) -> Response:
    """`body` with its ETag and Cache-Control, or an empty 304 when the client's
    If-None-Match already names that ETag."""
    headers = {"ETag": etag, "Cache-Control": f"public, max-age={max_age_s}"}
    header = request.headers.get("if-none-match")
    if header is not None and _matches(header, etag):
        return Response(status_code=304, headers=headers)
    return Response(body, media_type=media_type, headers=headers)
