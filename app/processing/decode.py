"""From stored (or uploaded) bytes to a validated `Trip`, with every size limit enforced.

Shared by the upload endpoint (to answer 400/413/415/422 before the 202) and the workers (which
decode the stored raw body again). New upload formats register a decoder for their media type
(`register_trip_decoder`); e.g. Sensor Logger's zip export as ``application/zip``.
"""

from __future__ import annotations

import hashlib
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import orjson

from app.trips import Trip, TripError
from app.trips.parse import TripLimits, parse_trip

JSON_MEDIA_TYPE = "application/json"
CONTENT_ENCODINGS = frozenset({"identity", "gzip", "x-gzip"})
_ACCEPTED_CHARSETS = frozenset({"utf-8", "utf8"})


class BodyTooLargeError(Exception):
    """The body (or its decompressed form) is larger than the configured cap."""

    def __init__(self, limit_bytes: int, what: str = "request body") -> None:
        super().__init__(f"{what} exceeds {limit_bytes} bytes")
        self.limit_bytes = limit_bytes


class UnsupportedBodyError(Exception):
    """A media type or content encoding the service does not read."""


class MalformedBodyError(Exception):
    """Bytes that are not what their headers claim (corrupt gzip, invalid JSON)."""


TripDecoder = Callable[[bytes, TripLimits], Trip]
_DECODERS: dict[str, TripDecoder] = {}


def register_trip_decoder(media_type: str, decoder: TripDecoder) -> None:
    """Accept uploads of `media_type`; `decoder(body, limits)` returns a Trip or raises
    TripError (422) or MalformedBodyError (400)."""
    _DECODERS[media_type.lower()] = decoder


def accepted_media_types() -> list[str]:
    return sorted(_DECODERS)


def media_type_of(content_type: str | None) -> str:
    """The media type of a Content-Type header, checked against the registered decoders."""
    if not content_type:
        raise UnsupportedBodyError(
            f"Content-Type is missing; send one of: {', '.join(accepted_media_types())}"
        )
    media, _, params = content_type.partition(";")
    media = media.strip().lower()
    if media not in _DECODERS:
        raise UnsupportedBodyError(
            f"Content-Type {media!r} is not accepted; send one of: "
            f"{', '.join(accepted_media_types())}"
        )
    for param in params.split(";"):
        key, _, value = param.partition("=")
        if key.strip().lower() == "charset" and value.strip().strip('"').lower() not in (
            _ACCEPTED_CHARSETS
        ):
            raise UnsupportedBodyError(f"charset {value.strip()!r} is not accepted; use utf-8")
    return media


def content_encoding_of(header: str | None) -> str:
    enc = (header or "identity").strip().lower()
    if enc not in CONTENT_ENCODINGS:
        raise UnsupportedBodyError(
            f"Content-Encoding {enc!r} is not accepted; use gzip or identity"
        )
    return "gzip" if enc == "x-gzip" else enc


def gunzip_capped(data: bytes, max_bytes: int) -> bytes:
    """Decompress (possibly multi-member) gzip, stopping as soon as the output passes
    `max_bytes`, so a gzip bomb costs at most `max_bytes` of memory and little time."""
    out: list[bytes] = []
    total = 0
    rest = data
    while True:
        d = zlib.decompressobj(16 + zlib.MAX_WBITS)
        chunk = rest
        while chunk:
            try:
                piece = d.decompress(chunk, max_bytes - total + 1)
            except zlib.error as exc:
                raise MalformedBodyError(f"corrupt gzip data: {exc}") from None
            total += len(piece)
            if total > max_bytes:
                raise BodyTooLargeError(max_bytes, "decompressed body")
            out.append(piece)
            chunk = d.unconsumed_tail
            if d.eof:
                break
        if not d.eof:
            raise MalformedBodyError("truncated gzip data")
        rest = d.unused_data
        if not rest.strip(b"\x00"):
            return b"".join(out)


def gzip_bytes(data: bytes) -> bytes:
    """Compress for storage (mtime 0: identical bodies give identical blobs)."""
    import gzip

    return gzip.compress(data, compresslevel=6, mtime=0)


@dataclass(frozen=True)
class DecodedUpload:
    trip: Trip
    body: bytes  # the decompressed body
    sha256: str
    media_type: str


def decode_trip(body: bytes, media_type: str, limits: TripLimits) -> Trip:
    decoder = _DECODERS.get(media_type)
    if decoder is None:
        raise UnsupportedBodyError(f"no decoder for {media_type!r}")
    return decoder(body, limits)


def decode_upload(
    payload: bytes, media_type: str, encoding: str, limits: TripLimits
) -> DecodedUpload:
    """Decompress (capped), decode and validate an upload. CPU-bound: call off the event loop."""
    if encoding == "gzip":
        body = gunzip_capped(payload, limits.max_decompressed_bytes)
    else:
        if len(payload) > limits.max_decompressed_bytes:
            raise BodyTooLargeError(limits.max_decompressed_bytes, "body")
        body = payload
    trip = decode_trip(body, media_type, limits)
    return DecodedUpload(trip, body, hashlib.sha256(body).hexdigest(), media_type)


def _decode_json(body: bytes, limits: TripLimits) -> Trip:
    try:
        doc = orjson.loads(body)
    except orjson.JSONDecodeError as exc:
        raise MalformedBodyError(f"body is not valid JSON: {exc}") from None
    return parse_trip(doc, limits)


register_trip_decoder(JSON_MEDIA_TYPE, _decode_json)

__all__ = [
    "BodyTooLargeError",
    "DecodedUpload",
    "MalformedBodyError",
    "TripError",
    "UnsupportedBodyError",
    "decode_trip",
    "decode_upload",
    "gunzip_capped",
    "gzip_bytes",
    "register_trip_decoder",
]
