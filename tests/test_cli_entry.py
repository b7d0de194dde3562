"""The console script's entry point (`app.entry`): `roadgrade estimate`'s trip reader started
before the command line's imports, for exactly the trips the command will read, and adopted
by the command (or stopped)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from fresh_interpreter import assert_check_passes

from app.entry import ESTIMATE_VALUE_OPTIONS, ROOT_FLAGS, estimate_trip_args


@pytest.mark.parametrize(
    ("argv", "trips"),
    [
        (["estimate", "--out", "o.geojson", "a.json", "b.json.gz"], ["a.json", "b.json.gz"]),
        (["--debug", "estimate", "a.json", "--roads", "r.osm", "--out=o.geojson"], ["a.json"]),
        (["estimate", "--param", "x.y=1", "--param=z.w=2", "--out", "o", "t//a"], ["t/a"]),
        (["estimate", "--out", "o", "--", "--odd-name.json"], ["--odd-name.json"]),
        (["estimate", "--out", "o", "-"], ["-"]),
        (["estimate", "--out", "o"], None),  # no trip: nothing to read
        (["estimate", "--out"], None),  # the option's value missing: the command line says so
        (["estimate", "--help", "a.json"], None),
        (["estimate", "-h", "a.json"], None),
        (["estimate", "--no-such-option", "a.json"], None),
        (["simulate", "--out", "w", "a.json"], None),
        ([], None),
        (["--debug"], None),
    ],
)
def test_the_trips_are_read_from_the_arguments_as_the_command_reads_them(
    argv: list[str], trips: list[str] | None
) -> None:
    assert estimate_trip_args(argv) == trips


def _click_command(name: str | None):
    import typer.main

    from app.cli import _register, app

    _register()
    group = typer.main.get_command(app)
    return group if name is None else group.commands[name]  # type: ignore[attr-defined]


def test_the_option_tables_match_the_commands_definitions() -> None:
    """An option added to `roadgrade estimate` (or the root) must be added to app.entry too,
    or a call using it would get no early reader (a lost speed-up, not a wrong result)."""
    estimate = _click_command("estimate")
    taking_value = {
        opt
        for p in estimate.params
        if p.param_type_name == "option" and not p.is_flag
        for opt in p.opts
    }
    assert taking_value == ESTIMATE_VALUE_OPTIONS
    root = _click_command(None)
    root_flags = {
        opt for p in root.params if p.param_type_name == "option" and p.is_flag for opt in p.opts
    }
    assert root_flags - {"--help"} == ROOT_FLAGS
    assert all(p.is_flag for p in root.params if p.param_type_name == "option")


# In a fresh interpreter: a fork needs a process with no other thread.
_ADOPT_CHECK = r"""
import os, sys
from pathlib import Path
import numpy as np
from app.entry import _start_estimate_reader
from app.trips import Trip, reader
from app.trips.parse import parse_trip_bytes, read_trip_file
from app.trips.prefetch import TripPrefetch

world = Path(sys.argv[1])
good = sorted((world / "trips").glob("*.json.gz"))[:2]
argv = ["estimate", "--roads", str(world / "roads.geojson"), "--out", "o.geojson"]
argv += [str(p) for p in good]

_start_estimate_reader(argv)
pid = reader.early_pid()
assert pid > 0
got = TripPrefetch.adopt(good)  # the command's list: Paths
assert got is not None and got.in_process and got._pid == pid and reader.early_pid() == 0
trips = list(got)
assert [n for n, _ in trips] == [str(p) for p in good]
for (_, trip), p in zip(trips, good):
    want = parse_trip_bytes(read_trip_file(p))
    assert isinstance(trip, Trip) and trip.trip_id == want.trip_id
    assert np.array_equal(trip.gyroscope.xyz, want.gyroscope.xyz)

# another list of trips: not adopted, and the early reader is stopped and reaped
_start_estimate_reader(argv)
pid = reader.early_pid()
assert pid > 0
assert TripPrefetch.adopt(good[::-1]) is None and reader.early_pid() == 0
try:
    os.kill(pid, 0)
    raise AssertionError("the early reader is still there after it was not adopted")
except ProcessLookupError:
    pass
assert TripPrefetch.adopt(good) is None  # nothing left to adopt
print("ok")
"""


def test_the_command_adopts_the_early_reader_only_for_its_own_trips(small_world) -> None:
    _, world = small_world
    assert_check_passes(_ADOPT_CHECK, str(world))


def test_a_usage_error_leaves_no_reader_behind(small_world, tmp_path: Path) -> None:
    """The early reader started, then the command line refuses the call (no --out): it
    says so at once, and no reader process outlives it."""
    _, world = small_world
    trip = sorted((world / "trips").glob("*.json.gz"))[0]
    script = (
        "import os, sys; sys.argv = ['roadgrade', 'estimate', sys.argv[1]]\n"
        "from app.trips import reader\n"
        "import app.entry\n"
        "try:\n"
        "    app.entry.main()\n"
        "finally:\n"
        "    print('pid', reader.early_pid(), file=sys.stderr)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", script, str(trip)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2 and "Missing option '--out'" in proc.stderr, proc.stderr
    pid = int(proc.stderr.split("pid ")[1].split()[0])
    assert pid > 0  # it had started
    with pytest.raises(ProcessLookupError):
        import os

        os.kill(pid, 0)


def test_the_early_reader_forks_before_numpy_is_imported() -> None:
    """The point of app.trips.reader: its child gunzips the first file while numpy and the
    parser import, so nothing on the way to the fork may import numpy."""
    check = (
        "import sys, app.entry, app.trips.reader\n"
        "heavy = [m for m in sys.modules if m.split('.')[0] in ('numpy', 'orjson', 'typer')]\n"
        "assert not heavy, heavy\n"
        "print('ok')\n"
    )
    assert_check_passes(check)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_malloc_keeps_freed_memory_for_estimate() -> None:
    """`roadgrade estimate` asks glibc to keep freed blocks (app.entry.keep_freed_memory);
    in a fresh interpreter, as the console script does before its fork."""
    check = "from app.entry import keep_freed_memory; print(keep_freed_memory())"
    proc = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True)
    assert proc.stdout.strip() == "True", proc.stderr


def test_the_call_keeps_what_decides_the_parameters() -> None:
    from app.entry import EstimateCall, parse_estimate_call

    argv = ["estimate", "--config", "a.toml", "--param", "x.y=1", "--param=z.w=2"]
    argv += ["--method", "mean", "--config=b.toml", "--out", "o", "t.json"]
    call = parse_estimate_call(argv)
    assert call == EstimateCall(["t.json"], "b.toml", ("x.y=1", "z.w=2"), "mean")
    assert call.overrides() == ["x.y=1", "z.w=2", "aggregation.method=mean"]


# In a fresh interpreter (a fork needs a process with no other thread): the reader's timelines
# are the ones the batch would compute, they are used, and not where the parameters differ.
_TIMELINE_CHECK = r"""
import sys
from pathlib import Path
import numpy as np
import app.estimation.batch as batch
from app.entry import EstimateCall, timeline_preparer
from app.estimation.config import load_params
from app.roads import build_network, read_roads
from app.trips.prefetch import TripPrefetch

world = Path(sys.argv[1])
paths = sorted((world / "trips").glob("*.json.gz"))[:3]
net = build_network(read_roads(world / "roads.geojson"))
params = load_params(None)
given = []
estimate = batch.estimate_trip
def spy(*args, timeline=None, **kwargs):
    given.append(timeline is not None)
    return estimate(*args, timeline=timeline, **kwargs)
batch.estimate_trip = spy

def run(call):
    files = TripPrefetch(paths, parse=True, prepare=timeline_preparer(call) if call else None)
    assert files.in_process
    return batch.run_batch(paths, net, None, params, prefetch=files)

plain = run(None)
assert given == [False] * len(paths)
given.clear()
ahead = run(EstimateCall([str(p) for p in paths]))
assert given == [True] * len(paths), given
given.clear()
other = run(EstimateCall([str(p) for p in paths], params=("preprocess.lowpass_cutoff_hz=3",)))
assert given == [False] * len(paths), given  # the reader's parameters were not the batch's
for r in (ahead, other):
    assert [t.offset_deg for t in r.trips] == [t.offset_deg for t in plain.trips]
    assert sorted(r.estimates) == sorted(plain.estimates) and plain.estimates
    for sid, est in plain.estimates.items():
        assert np.array_equal(r.estimates[sid].grade_deg, est.grade_deg, equal_nan=True)
print("ok")
"""


def test_the_readers_timelines_are_used_only_for_the_same_parameters(small_world) -> None:
    _, world = small_world
    assert_check_passes(_TIMELINE_CHECK, str(world), timeout_s=600)
