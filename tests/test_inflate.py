"""gzip decompression (app.trips.inflate): ISA-L's inflate, a declared dependency, behaves as
zlib does on every kind of input the parsers see: whole, capped (a bomb), truncated, corrupt,
several members, trailing bytes."""

from __future__ import annotations

import gzip
import zlib

import pytest

from app.trips import inflate
from app.trips.parse import TripError, decompress_gzip

GOOD = gzip.compress(b'{"a": 1}' * 1000)
CASES = {
    "whole": (GOOD, 10**6),
    "bomb": (gzip.compress(b" " * 100_000), 1000),
    "truncated": (GOOD[: len(GOOD) // 2], 10**6),
    "two members": (GOOD + gzip.compress(b"xx"), 10**6),
    "trailing bytes": (GOOD + b"garbage", 10**6),
}


def test_isal_is_the_inflate_in_use() -> None:
    assert inflate._inflate.__name__.endswith("isal_zlib")


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_same_as_zlib(case: str) -> None:
    data, cap = CASES[case]
    ours, ref = inflate.gzip_decompressobj(), zlib.decompressobj(16 + zlib.MAX_WBITS)
    out, want = ours.decompress(data, cap + 1), ref.decompress(data, cap + 1)
    assert out == want
    assert ours.eof == ref.eof and ours.unused_data == ref.unused_data
    assert bool(ours.unconsumed_tail) == bool(ref.unconsumed_tail)


def test_corrupt_data_is_a_clear_trip_error() -> None:
    with pytest.raises(TripError, match="corrupt gzip data"):
        decompress_gzip(b"\x1f\x8b" + b"not gzip at all", 10**6)
    with pytest.raises(TripError, match="exceeds 1000 bytes"):
        decompress_gzip(CASES["bomb"][0], 1000)
    with pytest.raises(TripError, match="truncated"):
        decompress_gzip(CASES["truncated"][0], 10**6)
