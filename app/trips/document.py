"""A trip document's JSON, its large arrays of numbers read straight into numpy.

`orjson.loads` makes a Python float of every number and `np.asarray` then reads them back: for
an hour at 200 Hz (7.6 million numbers, 76 MB of JSON) 0.5 s and 0.3 s, most of what a trip
costs to load. `loads_document` returns the same document as `orjson.loads`, except that each
array of at least `MIN_ARRAY_BYTES` under ``streams.<stream>.<key>`` is a `NumberArray`: its
float64 values, read by simdjson (`pysimdjson`, ``as_buffer``) without a Python object per
number; `app.trips.parse` takes a `NumberArray` where it would take the list.

How, and why the document is the same:

1. Each ``[`` is paired with the next ``]``; a pair spanning `MIN_ARRAY_BYTES` or more is a
   candidate, cut out of the text and replaced by a string token holding a random nonce
   (``"roadgrade-array-<nonce>-<k>"``, which no document can contain by design).
2. That skeleton (the text without its big arrays: a few kB) is parsed by orjson. Every
   candidate's token must come back as a value at ``streams.<stream>.<key>``: then the token
   was lexed as a whole value where the candidate stood, so the candidate's text stood in a
   value's place in the original, and the original is the skeleton with each token replaced
   by the candidate's text (JSON's grammar is context-free: a value's text means the same
   wherever it stands).
3. Each candidate is read by simdjson as an array of numbers only; simdjson parses numbers as
   orjson does (correctly rounded doubles; integers as the nearest double), and where it
   refuses one (null, true, an integer beyond 64 bits, anything that is not a flat array of
   numbers) orjson reads that candidate instead, as a list, exactly as in the whole document.

Anything else (a candidate's token missing or elsewhere, because a ``[`` stood inside a string
or a key repeats, a skeleton orjson rejects, more than `MAX_BRACKETS` bracket pairs, no
simdjson installed) parses the whole text with orjson, whose error, if any, is the document's.
`tests/test_trip_document.py` checks the edge cases against orjson.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson

try:
    import simdjson
except ImportError:  # a platform without its wheels: orjson for the whole document
    simdjson = None  # type: ignore[assignment]

# An array this long in the text (about 13,000 numbers) is read straight into numpy.
MIN_ARRAY_BYTES = 1 << 18
# More bracket pairs than this: not a trip as loggers write them; parsed the plain way.
MAX_BRACKETS = 4096


@dataclass(frozen=True)
class NumberArray:
    """A JSON array of numbers as read into numpy: (n,) float64, owned by nobody else."""

    values: np.ndarray

    def __len__(self) -> int:
        return int(self.values.size)


def loads_document(data: bytes) -> Any:
    """`orjson.loads(data)`, with the large arrays of numbers under ``streams.*.*`` as
    `NumberArray`s. Raises `orjson.JSONDecodeError` for invalid JSON, as orjson does."""
    if simdjson is None or len(data) < MIN_ARRAY_BYTES:
        return orjson.loads(data)
    spans = _candidate_spans(data)
    if not spans:
        return orjson.loads(data)
    nonce = os.urandom(16).hex()
    tokens = [f"roadgrade-array-{nonce}-{k}" for k in range(len(spans))]
    pieces: list[bytes] = []
    at = 0
    for (a, b), token in zip(spans, tokens, strict=True):
        pieces += [data[at:a], b'"', token.encode(), b'"']
        at = b
    pieces.append(data[at:])
    try:
        skeleton = orjson.loads(b"".join(pieces))
    except orjson.JSONDecodeError:
        return orjson.loads(data)  # its own error, or the document after all
    places = _token_places(skeleton, set(tokens))
    if places is None or len(places) != len(tokens):
        return orjson.loads(data)
    view = memoryview(data)
    parser = simdjson.Parser()
    for token, (a, b) in zip(tokens, spans, strict=True):
        stream, key = places[token]
        text = view[a:b]
        try:
            value: Any = NumberArray(_numbers(parser, text))
        except Exception:  # not numbers only, or not as simdjson reads them: orjson's list
            try:
                value = orjson.loads(text)
            except orjson.JSONDecodeError:
                return orjson.loads(data)
        stream[key] = value
    return skeleton


def _numbers(parser: Any, text: memoryview) -> np.ndarray:
    """A flat JSON array of numbers as (n,) float64; raises where simdjson reads it otherwise."""
    parsed = parser.parse(text)
    try:
        if not isinstance(parsed, simdjson.Array):
            raise TypeError("not an array")
        return np.frombuffer(parsed.as_buffer(of_type="d"), dtype=np.float64)
    finally:
        del parsed  # the parser is reused only once no document of it is alive


def _candidate_spans(data: bytes) -> list[tuple[int, int]]:
    """[start, end) of every ``[ ... ]`` (to the next ``]``) of `MIN_ARRAY_BYTES` or more."""
    spans: list[tuple[int, int]] = []
    at = 0
    for _ in range(MAX_BRACKETS):
        a = data.find(b"[", at)
        if a < 0:
            return spans
        b = data.find(b"]", a + 1)
        if b < 0:
            return spans
        if b + 1 - a >= MIN_ARRAY_BYTES:
            spans.append((a, b + 1))
        at = b + 1
    return []


def _token_places(skeleton: Any, tokens: set[str]) -> dict[str, tuple[dict[str, Any], str]] | None:
    """Where each token stands as ``skeleton["streams"][stream][key]``: (that stream's object,
    key) by token; None when the skeleton has no such layout."""
    if not isinstance(skeleton, dict):
        return None
    streams = skeleton.get("streams")
    if not isinstance(streams, dict):
        return None
    places: dict[str, tuple[dict[str, Any], str]] = {}
    for stream in streams.values():
        if not isinstance(stream, dict):
            continue
        for key, value in stream.items():
            if isinstance(value, str) and value in tokens:
                places[value] = (stream, key)
    return places
