"""`loads_document`: the same document as `orjson.loads`, its large number arrays under
``streams.*.*`` read straight into numpy, and orjson's own error for every invalid text; a
`Trip` parsed from it is the `Trip` parsed from orjson's document, bit for bit."""

from __future__ import annotations

import dataclasses
import gzip
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pytest

import app.trips.document as document
from app.trips import TripError, parse_trip
from app.trips.document import NumberArray, loads_document
from app.trips.parse import parse_trip_bytes

pytest.importorskip("simdjson")  # a core dependency; the test of its absence is below


def _plain(value: Any) -> Any:
    """The document with every `NumberArray` as orjson's list would be after np.asarray."""
    if isinstance(value, NumberArray):
        return ("array", value.values.tobytes())
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        if value and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
            return ("array", np.asarray(value, dtype=np.float64).tobytes())
        return [_plain(v) for v in value]
    return value


def _same_as_orjson(text: bytes) -> Any:
    """loads_document(text) agrees with orjson.loads(text): the same document, or the same
    error message."""
    try:
        want = orjson.loads(text)
    except orjson.JSONDecodeError as exc:
        with pytest.raises(orjson.JSONDecodeError) as got:
            loads_document(text)
        assert str(got.value) == str(exc)
        return None
    got_doc = loads_document(text)
    assert _plain(got_doc) == _plain(want)
    return got_doc


def _doc(t: str, x: str = "[1, 2]", extra: str = "") -> bytes:
    return (
        '{"schema": "roadgrade.trip/v1", "trip_id": "a", "device_id": "d", '
        f'"streams": {{"accelerometer": {{"t": {t}, "x": {x}}}}}{extra}}}'
    ).encode()


@pytest.fixture
def small_arrays(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every array of 8 bytes or more is a candidate: the edge cases stay small."""
    monkeypatch.setattr(document, "MIN_ARRAY_BYTES", 8)


NUMBERS = "[0.5, 1, -0, -0.0, 1e-400, 12345678901234567890, 9007199254740993, 2.5e-320, 7]"


@pytest.mark.usefixtures("small_arrays")
@pytest.mark.parametrize(
    "text",
    [
        _doc(NUMBERS),  # numbers as orjson reads them, signed zeros included
        _doc("[1, null, 3.5, 4]"),  # null: orjson's list (NaN later), not simdjson's refusal
        _doc("[1, true, 3.5, 4]"),
        _doc("[1, 123456789012345678901234, 3]"),  # beyond 64 bits: orjson's float
        _doc("[1, 1e400, 3, 4, 5]"),  # orjson's error: infinity
        _doc("[1, 2, 3, 4,]"),  # trailing comma
        _doc("[01, 2, 3, 4]"),
        _doc("[1, 2, NaN, 4]"),
        _doc("[1,\f2, 3, 4, 5]"),  # a form feed is no JSON whitespace
        _doc("[[1, 2], [3, 4]]"),  # nested: the candidate ends inside
        _doc("[1, 2, 3, 4]", x='"a [1, 2, 3, 4] b"'),  # brackets inside a string
        _doc("[1, 2, 3, 4]", x='"[1, 2, 3, 4]"'),
        _doc("[1, 2, 3, 4]", extra=', "streams": {"gyroscope": {"t": [5, 6, 7, 8, 9]}}'),
        _doc('[1, 2, 3, 4], "t": [5, 6, 7, 8, 9]'),  # a repeated key: the last one counts
        _doc("[1, 2, 3, 4]", extra=', "other": [9, 8, 7, 6, 5]'),  # elsewhere: orjson's list
        b'{"trip_id": [1, 2, 3, 4, 5], "streams": {"gps": {"t": [1, 2, 3, 4, 5]}}}',
        b'{"streams": {"gps": {"deep": {"t": [1, 2, 3, 4, 5]}}}}',
        b'{"streams": [[1, 2, 3, 4, 5]]}',
        b"[1, 2, 3, 4, 5, 6]",
        b'{"streams": {"gps": {"t": [1, 2, 3, 4, 5]}}',  # truncated
        b'{"streams": {"gps": {[1, 2, 3, 4, 5]: 1}}}',  # an array as a key
        b'{"streams": {"gps": {"t": [1, 2, 3, 4, 5]}}} trailing',
        b'{"streams": {"gps": {"t": [1, 2, 3, 4, 5' + b"]" * 3,
        b'{"streams": {"gps": {"t": "roadgrade-array-0-0"}}}',
    ],
)
def test_the_same_document_or_the_same_error_as_orjson(text: bytes) -> None:
    _same_as_orjson(text)


def test_numbers_are_read_into_numpy_where_they_can_be(small_arrays: None) -> None:
    got = _same_as_orjson(_doc(NUMBERS))
    t = got["streams"]["accelerometer"]["t"]
    assert isinstance(t, NumberArray) and t.values.dtype == np.float64
    assert t.values.flags.writeable
    assert np.signbit(t.values[2:4]).tolist() == [False, True]  # -0 is orjson's int 0
    with_null = _same_as_orjson(_doc("[1, null, 3.5, 4]"))
    assert with_null["streams"]["accelerometer"]["t"] == [1, None, 3.5, 4]  # orjson's list


def test_without_simdjson_the_document_is_orjsons(
    small_arrays: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(document, "simdjson", None)
    got = loads_document(_doc(NUMBERS))
    assert got == orjson.loads(_doc(NUMBERS))


def _same_trip(a: Any, b: Any) -> bool:
    if dataclasses.is_dataclass(a):
        return all(
            _same_trip(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a)
        )
    if isinstance(a, np.ndarray):
        return (
            a.dtype == b.dtype
            and a.shape == b.shape
            and np.array_equal(a, b, equal_nan=True)
            and np.array_equal(np.signbit(a), np.signbit(b))
        )
    return bool(a == b)


def test_a_trip_is_the_same_bit_for_bit(small_world) -> None:
    """Real-sized arrays (the default threshold) on the simulated fleet's trips."""
    _, world = small_world
    for path in sorted((Path(world) / "trips").glob("*.json.gz"))[:3]:
        data = gzip.decompress(path.read_bytes())
        doc = loads_document(data)
        assert isinstance(doc["streams"]["gyroscope"]["x"], NumberArray)  # the fast path ran
        assert _same_trip(parse_trip(doc), parse_trip(orjson.loads(data)))
        assert _same_trip(parse_trip_bytes(data), parse_trip(orjson.loads(data)))


@pytest.mark.usefixtures("small_arrays")
def test_the_size_limit_and_its_message_hold_for_numpy_arrays() -> None:
    from app.trips.parse import TripLimits

    text = (
        b'{"schema": "roadgrade.trip/v1", "trip_id": "a", "device_id": "d", "streams": {'
        b'"accelerometer": {"t": [1, 2, 3, 4, 5, 6, 7, 8], "x": [1], "y": [1], "z": [1]}, '
        b'"gyroscope": {"t": [1], "x": [1], "y": [1], "z": [1]}}}'
    )
    assert isinstance(loads_document(text)["streams"]["accelerometer"]["t"], NumberArray)
    limits = TripLimits(max_samples_per_stream=5)
    messages = []
    for doc in (loads_document(text), orjson.loads(text)):
        with pytest.raises(TripError) as exc:
            parse_trip(doc, limits)
        messages.append(str(exc.value))
    assert messages[0] == messages[1] and "8 samples exceed the limit of 5" in messages[0]
