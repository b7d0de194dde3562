"""`TripPrefetch`: trip files read ahead in a thread give the same bytes, in order, with each
unreadable file's error in its place, and stop when closed."""

from __future__ import annotations

import gzip
import threading
from pathlib import Path

import pytest

from app.trips import TripError
from app.trips.parse import TripLimits, read_trip_file
from app.trips.prefetch import TripPrefetch


def _files(tmp_path: Path) -> list[Path]:
    plain = tmp_path / "a.json"
    plain.write_bytes(b'{"a": 1}')
    packed = tmp_path / "b.json.gz"
    packed.write_bytes(gzip.compress(b'{"b": 2}'))
    missing = tmp_path / "missing.json.gz"
    corrupt = tmp_path / "c.json.gz"
    corrupt.write_bytes(b"\x1f\x8b" + b"not gzip at all")
    return [plain, packed, missing, corrupt]


def test_files_come_in_order_with_errors_in_their_place(tmp_path: Path) -> None:
    paths = _files(tmp_path)
    with TripPrefetch(paths) as files:
        got = list(files)
    assert [name for name, _ in got] == [str(p) for p in paths]
    assert got[0][1] == b'{"a": 1}'
    assert got[1][1] == b'{"b": 2}'  # gunzipped
    assert isinstance(got[2][1], TripError) and "cannot read" in str(got[2][1])
    assert isinstance(got[3][1], TripError) and "corrupt gzip" in str(got[3][1])
    assert list(files) == []  # a second pass ends at once, it does not hang


def test_the_decompressed_size_limit_holds_in_the_thread(tmp_path: Path) -> None:
    bomb = tmp_path / "bomb.json.gz"
    bomb.write_bytes(gzip.compress(b" " * 100_000))
    limits = TripLimits(max_decompressed_bytes=1000)
    with pytest.raises(TripError, match="exceeds 1000 bytes"):
        read_trip_file(bomb, limits)
    with TripPrefetch([bomb], limits) as files:
        [(_, got)] = list(files)
    assert isinstance(got, TripError) and "exceeds 1000 bytes" in str(got)


def test_close_stops_the_reader_without_reading_everything(tmp_path: Path) -> None:
    paths = []
    for i in range(20):
        p = tmp_path / f"{i}.json"
        p.write_bytes(b"{}")
        paths.append(p)
    files = TripPrefetch(paths, ahead=1)
    first = next(iter(files))
    assert first == (str(paths[0]), b"{}")
    files.close()
    assert not any(t.name == "trip-prefetch" and t.is_alive() for t in threading.enumerate())
