"""Streaming request bodies with a size cap (chunked transfers included)."""

from __future__ import annotations

from fastapi import Request

from app.api.errors import BadRequestError
from app.processing.decode import BodyTooLargeError


async def read_body_capped(request: Request, max_bytes: int) -> bytes:
    """The raw (still content-encoded) body; 413 as soon as it passes `max_bytes`.

    A declared Content-Length above the cap is refused before reading anything; a chunked
    body, or one whose Content-Length lies, is counted while it streams.
    """
    declared = request.headers.get("content-length")
    if declared is not None:
        try:
            length = int(declared)
        except ValueError:
            raise BadRequestError("invalid Content-Length header") from None
        if length < 0:
            raise BadRequestError("invalid Content-Length header")
        if length > max_bytes:
            raise BodyTooLargeError(max_bytes)
    buf = bytearray()
    async for chunk in request.stream():
        buf += chunk
        if len(buf) > max_bytes:
            raise BodyTooLargeError(max_bytes)
    return bytes(buf)
