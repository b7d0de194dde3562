"""`TripPrefetch`: trip files read ahead (the bytes by a thread, parsed trips by a reader
process) come in order, with each unreadable file's error in its place, and stop when closed."""

from __future__ import annotations

import gzip
import threading
from pathlib import Path

import pytest
from fresh_interpreter import assert_check_passes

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


# --- the reader process (parse=True) ---------------------------------------------------------
# Each check runs in a fresh interpreter: a fork needs a process with no other thread, which a
# test session (with its fixtures' threads) does not promise.

_PROCESS_CHECKS = r"""
import gzip, os, signal, sys, threading, time
from pathlib import Path
import numpy as np
from app.trips import Trip, TripError
from app.trips.parse import parse_trip_bytes, read_trip_file
from app.trips.prefetch import TripPrefetch, fork_available

world, tmp = Path(sys.argv[1]), Path(sys.argv[2])
good = sorted((world / "trips").glob("*.json.gz"))[:2]
missing = tmp / "missing.json.gz"
corrupt = tmp / "c.json.gz"
corrupt.write_bytes(b"\x1f\x8b" + b"not gzip at all")
broken = tmp / "broken.json"
broken.write_bytes(b'{"schema": "roadgrade.trip/v1", "streams": [1, 2')
paths = [good[0], missing, corrupt, broken, good[1]]
assert fork_available()
with TripPrefetch(paths, parse=True) as files:
    assert files.in_process
    got = list(files)
    pid = files._pid
assert [n for n, _ in got] == [str(p) for p in paths]
for (_, trip), p in zip([got[0], got[4]], [good[0], good[1]]):
    want = parse_trip_bytes(read_trip_file(p))
    assert isinstance(trip, Trip) and trip.trip_id == want.trip_id
    for name in ("accelerometer", "gyroscope"):
        a, b = getattr(trip, name), getattr(want, name)
        assert np.array_equal(a.t_s, b.t_s) and np.array_equal(a.xyz, b.xyz)
    assert np.array_equal(trip.gps.lat_deg, want.gps.lat_deg)
    assert trip.notes == want.notes
assert isinstance(got[1][1], TripError) and "cannot read" in str(got[1][1])
assert isinstance(got[2][1], TripError) and "corrupt gzip" in str(got[2][1])
assert isinstance(got[3][1], TripError) and "not valid JSON" in str(got[3][1])
assert pid <= 0  # reaped at the end: no zombie
assert list(files) == []

# the arrays come in a memory file, mapped and writable; without memfd, in the stream
trip = got[0][1]
assert not trip.accelerometer.xyz.flags.owndata and trip.accelerometer.xyz.flags.writeable
trip.accelerometer.xyz[0, 0] += 1.0  # a private mapping: changing it is allowed
import app.trips.reader as reader
reader._memfd = lambda: -1
with TripPrefetch(good, parse=True) as files:
    streamed = list(files)
for (_, a), (_, b) in zip(streamed, [got[0], got[4]]):
    assert np.array_equal(a.gyroscope.xyz, b.gyroscope.xyz)

# closed early: the reader is stopped and reaped, not left running
files = TripPrefetch(good * 10, parse=True)
pid = files._pid
next(files)
files.close()
try:
    os.kill(pid, 0)
    raise AssertionError("the reader process is still there after close()")
except ProcessLookupError:
    pass

# a reader that dies: a clear error naming the file it was on, no hang
files = TripPrefetch(good * 3, parse=True)
next(files)
os.kill(files._pid, signal.SIGKILL)
t = time.monotonic()
try:
    while True:
        next(files)
    raise AssertionError("no error after the reader was killed")
except RuntimeError as exc:
    assert "ended early" in str(exc) and "signal 9" in str(exc), exc
    assert str(good[0]) in str(exc) or str(good[1]) in str(exc)
assert time.monotonic() - t < 10

# another thread alive: no fork, the thread reads the bytes instead
stop = threading.Event()
other = threading.Thread(target=stop.wait)
other.start()
assert not fork_available()
with TripPrefetch(good, parse=True) as files:
    assert not files.in_process
    assert all(isinstance(d, bytes) for _, d in files)
stop.set()
other.join()
print("ok")
"""


def test_the_reader_process_parses_in_order_and_fails_loudly(small_world, tmp_path: Path) -> None:
    _, world = small_world
    assert_check_passes(_PROCESS_CHECKS, str(world), str(tmp_path))


_BATCH_CHECK = r"""
import sys
from pathlib import Path
import numpy as np
from app.estimation.batch import run_batch
from app.estimation.config import load_params
from app.elevation import open_dem
from app.roads import build_network, read_roads
from app.trips.prefetch import TripPrefetch

world = Path(sys.argv[1])
paths = sorted((world / "trips").glob("*.json.gz"))
net = build_network(read_roads(world / "roads.geojson"))
dem = open_dem(world / "dem.tif")
params = load_params(None)
proc = TripPrefetch(paths, parse=True)
assert proc.in_process
a = run_batch(paths, net, dem, params, prefetch=proc)
b = run_batch(paths, net, dem, params, prefetch=TripPrefetch(paths))
assert [t.trip_id for t in a.trips] == [t.trip_id for t in b.trips]
assert [t.offset_deg for t in a.trips] == [t.offset_deg for t in b.trips]
assert sorted(a.estimates) == sorted(b.estimates) and a.estimates
for sid in a.estimates:
    assert np.array_equal(a.estimates[sid].grade_deg, b.estimates[sid].grade_deg, equal_nan=True)
print("ok")
"""


def test_a_batch_gives_the_same_estimates_from_the_process_and_the_thread(small_world) -> None:
    _, world = small_world
    assert_check_passes(_BATCH_CHECK, str(world), timeout_s=600)


_AHEAD_CHECK = r"""
import socket, sys, time
from pathlib import Path
from app.trips.prefetch import TripPrefetch

world = Path(sys.argv[1])
good = sorted((world / "trips").glob("*.json.gz"))[:2]
files = TripPrefetch(good * 4, parse=True)
next(files)
time.sleep(2.0)  # the reader has parsed the second trip by now, and must not send it unasked
try:
    waiting = len(files._sock.recv(1 << 16, socket.MSG_PEEK | socket.MSG_DONTWAIT))
except BlockingIOError:
    waiting = 0
assert waiting == 0, f"{waiting} bytes of trips sent ahead, unasked"
assert [n for n, _ in files] == [str(p) for p in (good * 4)[1:]]  # the rest, in order
print("ok")
"""


def test_the_reader_process_is_one_trip_ahead_not_more(small_world) -> None:
    """A batch's trips must not pile up in memory files faster than they are estimated."""
    _, world = small_world
    assert_check_passes(_AHEAD_CHECK, str(world))
