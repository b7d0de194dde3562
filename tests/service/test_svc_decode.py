"""Body decoding: capped gzip, media types, encodings."""

from __future__ import annotations

import gzip
import zlib

import numpy as np
import pytest

from app.processing.decode import (
    BodyTooLargeError,
    MalformedBodyError,
    UnsupportedBodyError,
    content_encoding_of,
    decode_upload,
    gunzip_capped,
    media_type_of,
)
from app.trips import TripError
from app.trips.parse import TripLimits

from .tripdata import trip_bytes, trip_doc


def test_gunzip_capped_multi_member_and_limits() -> None:
    data = gzip.compress(b"hello ") + gzip.compress(b"world")
    assert gunzip_capped(data, 100) == b"hello world"
    assert gunzip_capped(gzip.compress(b"x" * 100), 100) == b"x" * 100
    with pytest.raises(BodyTooLargeError):
        gunzip_capped(gzip.compress(b"x" * 101), 100)
    with pytest.raises(MalformedBodyError, match="truncated"):
        gunzip_capped(gzip.compress(b"abc" * 100)[:-10], 1000)
    with pytest.raises(MalformedBodyError):
        gunzip_capped(b"", 10)
    with pytest.raises(MalformedBodyError):
        gunzip_capped(gzip.compress(b"a") + b"trailing garbage", 10)


def test_gzip_bomb_stops_at_the_cap() -> None:
    c = zlib.compressobj(9, zlib.DEFLATED, 16 + zlib.MAX_WBITS)
    bomb = c.compress(b"\0" * (512 << 20)) + c.flush()  # 512 MiB in ~0.5 MB
    with pytest.raises(BodyTooLargeError):
        gunzip_capped(bomb, 1 << 20)


@pytest.mark.parametrize(
    ("header", "ok"),
    [
        ("application/json", True),
        ("application/json; charset=UTF-8", True),
        ('application/json; charset="utf8"', True),
        ("application/json;charset=iso-8859-1", False),
        ("text/json", False),
        ("", False),
        (None, False),
    ],
)
def test_media_types(header: str | None, ok: bool) -> None:
    if ok:
        assert media_type_of(header) == "application/json"
    else:
        with pytest.raises(UnsupportedBodyError):
            media_type_of(header)


def test_content_encodings() -> None:
    assert content_encoding_of(None) == "identity"
    assert content_encoding_of("GZIP") == "gzip" and content_encoding_of("x-gzip") == "gzip"
    for bad in ("deflate", "br", "gzip, br"):
        with pytest.raises(UnsupportedBodyError):
            content_encoding_of(bad)


def test_decode_upload_hashes_the_decompressed_body() -> None:
    raw = trip_bytes(trip_doc("h"))
    a = decode_upload(raw, "application/json", "identity", TripLimits())
    b = decode_upload(gzip.compress(raw), "application/json", "gzip", TripLimits())
    assert a.sha256 == b.sha256 and a.trip.trip_id == "h"
    with pytest.raises(BodyTooLargeError):
        decode_upload(raw, "application/json", "identity", TripLimits(max_decompressed_bytes=10))
    with pytest.raises(TripError):
        decode_upload(b"{}", "application/json", "identity", TripLimits())


def test_a_barometer_survives_json_and_gzip_uploads() -> None:
    doc = trip_doc("b")
    t = doc["streams"]["accelerometer"]["t"][::10]
    doc["streams"]["barometer"] = {"t": t, "pressure": 1000.0 - 0.01 * (t - t[0])}
    doc["streams"]["gps"]["vertical_accuracy"] = np.full(doc["streams"]["gps"]["t"].size, 5.0)
    raw = trip_bytes(doc)
    for payload, encoding in ((raw, "identity"), (gzip.compress(raw), "gzip")):
        trip = decode_upload(payload, "application/json", encoding, TripLimits()).trip
        assert trip.barometer is not None and trip.notes == ()
        np.testing.assert_allclose(
            trip.barometer.pressure_hpa, doc["streams"]["barometer"]["pressure"]
        )
        np.testing.assert_array_equal(trip.gps.vertical_accuracy_m, 5.0)


def test_a_hostile_barometer_decodes_to_a_trip_without_it() -> None:
    doc = trip_doc("b")
    doc["streams"]["barometer"] = {"t": [1, 2, 3], "pressure": [None, "x", {}]}
    trip = decode_upload(trip_bytes(doc), "application/json", "identity", TripLimits()).trip
    assert trip.barometer is None
    (note,) = trip.notes
    assert note.startswith("streams.barometer.pressure: must be a flat array of numbers")
