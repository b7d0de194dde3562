"""From stored (or uploaded) bytes to a validated `Trip`, with every size limit enforced.

Shared by the upload endpoint (to answer 400/413/415/422 before the 202) and the workers (which
decode the stored raw body again). New upload formats register a decoder for their media type
(`register_trip_decoder`), or a converter (`register_upload_converter`) that turns the upload
into the contract's JSON before it is stored, e.g. Sensor Logger's zip export as
``application/zip``: the stored trip is then plain ``application/json`` and follows the JSON
path from there on.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass

import orjson

from app.trips import Trip, TripError
from app.trips.document import loads_document
from app.trips.inflate import ERRORS as INFLATE_ERRORS
from app.trips.inflate import gzip_decompressobj
from app.trips.parse import TripLimits, parse_trip

JSON_MEDIA_TYPE = "application/json"
ZIP_MEDIA_TYPE = "application/zip"
# The batches of one Sensor Logger HTTP Push session as stored by the ingest endpoint:
# {"schema": PUSH_SCHEMA, "trip_id", "device_id", "messages": [<push bodies>]}.
PUSH_MEDIA_TYPE = "application/vnd.roadgrade.sensorlogger-push+json"
PUSH_SCHEMA = "roadgrade.sensorlogger-push/v1"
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
# (body, limits, device_id of the uploading token or None) -> roadgrade.trip/v1 JSON bytes
UploadConverter = Callable[[bytes, TripLimits, str | None], bytes]
_DECODERS: dict[str, TripDecoder] = {}
_CONVERTERS: dict[str, UploadConverter] = {}


def register_trip_decoder(media_type: str, decoder: TripDecoder) -> None:
    """Accept uploads of `media_type`; `decoder(body, limits)` returns a Trip or raises
    TripError (422) or MalformedBodyError (400)."""
    _DECODERS[media_type.lower()] = decoder


def register_upload_converter(media_type: str, converter: UploadConverter) -> None:
    """Accept uploads of `media_type` by converting them to ``roadgrade.trip/v1`` JSON before
    they are stored. `converter(body, limits, device_id)` returns the JSON bytes or raises
    TripError (422) or MalformedBodyError (400); the stored trip is the JSON, so reprocessing
    needs no converter."""
    key = media_type.lower()
    _CONVERTERS[key] = converter

    def decode_converted(body: bytes, limits: TripLimits) -> Trip:
        return _decode_json(converter(body, limits, None), limits)

    _DECODERS[key] = decode_converted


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
        d = gzip_decompressobj()
        chunk = rest
        while chunk:
            try:
                piece = d.decompress(chunk, max_bytes - total + 1)
            except INFLATE_ERRORS as exc:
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
    payload: bytes,
    media_type: str,
    encoding: str,
    limits: TripLimits,
    *,
    device_id: str | None = None,
) -> DecodedUpload:
    """Decompress (capped), decode and validate an upload. CPU-bound: call off the event loop.

    A media type with a converter (e.g. ``application/zip``) is converted first: the returned
    `DecodedUpload` then holds the converted JSON as body and ``application/json`` as media
    type, which is what gets stored. `device_id` (the uploading token's device) becomes the
    converted trip's device_id.
    """
    converter = _CONVERTERS.get(media_type)
    if converter is not None and encoding == "gzip":
        # The stored raw body is the gzip as sent; a converted upload stores its JSON instead.
        raise UnsupportedBodyError(
            f"{media_type} is compressed already: send it without Content-Encoding"
        )
    if encoding == "gzip":
        body = gunzip_capped(payload, limits.max_decompressed_bytes)
    else:
        if len(payload) > limits.max_decompressed_bytes:
            raise BodyTooLargeError(limits.max_decompressed_bytes, "body")
        body = payload
    if converter is not None:
        body = converter(body, limits, device_id)
        media_type = JSON_MEDIA_TYPE
    trip = decode_trip(body, media_type, limits)
    return DecodedUpload(trip, body, hashlib.sha256(body).hexdigest(), media_type)


def _decode_json(body: bytes, limits: TripLimits) -> Trip:
    try:
        doc = loads_document(body)  # orjson's document, the big arrays read into numpy
    except orjson.JSONDecodeError as exc:
        raise MalformedBodyError(f"body is not valid JSON: {exc}") from None
    return parse_trip(doc, limits)


def _convert_sensorlogger_zip(body: bytes, limits: TripLimits, device_id: str | None) -> bytes:
    """Sensor Logger's zip export -> trip JSON, read in memory within the decompression cap
    (zip bombs and climbing member names are refused by `app.importers.archive`)."""
    from app.importers import ArchiveLimits, LoggerFormatError, import_sensorlogger
    from app.trips import trip_to_bytes

    if body[:4] != b"PK\x03\x04" and body[:4] != b"PK\x05\x06":
        raise MalformedBodyError("body is not a zip archive (a Sensor Logger zip export)")
    archive_limits = ArchiveLimits(max_total_bytes=limits.max_decompressed_bytes)
    try:
        result = import_sensorlogger(body, device_id=device_id, limits=archive_limits)
    except LoggerFormatError as exc:
        raise TripError("body", str(exc)) from None
    doc = dict(result.trip)
    # Kept with the stored trip for operators: what the conversion dropped or changed.
    doc["import"] = {"source_format": result.source_format, "notes": result.notes}
    return trip_to_bytes(doc)


def _decode_sensorlogger_push(body: bytes, limits: TripLimits) -> Trip:
    """One Sensor Logger HTTP Push session (`PUSH_SCHEMA`) -> Trip, assembled in any order."""
    from app.importers import LoggerFormatError, assemble_sensorlogger_push

    try:
        doc = orjson.loads(body)
    except orjson.JSONDecodeError as exc:
        raise MalformedBodyError(f"body is not valid JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("schema") != PUSH_SCHEMA:
        raise TripError("schema", f"must be {PUSH_SCHEMA!r}")
    messages = doc.get("messages")
    if not isinstance(messages, list):
        raise TripError("messages", "must be an array of Sensor Logger push bodies")
    ids = {k: doc.get(k) for k in ("trip_id", "device_id")}
    for key, value in ids.items():
        if not isinstance(value, str) or not value:
            raise TripError(key, "must be a non-empty string")
    try:
        result = assemble_sensorlogger_push(
            messages, trip_id=ids["trip_id"], device_id=ids["device_id"]
        )
    except LoggerFormatError as exc:
        raise TripError("messages", str(exc)) from None
    return parse_trip(result.trip, limits)


register_trip_decoder(JSON_MEDIA_TYPE, _decode_json)
register_upload_converter(ZIP_MEDIA_TYPE, _convert_sensorlogger_zip)
register_trip_decoder(PUSH_MEDIA_TYPE, _decode_sensorlogger_push)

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
    "register_upload_converter",
]
