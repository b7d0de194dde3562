"""The `roadgrade` console script's entry point (`python -m app` too).

`roadgrade estimate` hands its trip files to a reader process (`app.trips.prefetch`) that reads,
gunzips and parses them while this process imports the estimation modules. Started from the
command's body, the reader would first wait for the command line's own imports and argument
parsing (typer, click and every command's module: ~0.2 s of an hour-long trip's 2-3 s). So it
is started here (`app.trips.reader.start_early`: before numpy too), for the trip files
`parse_estimate_call` reads from the arguments the way the command will; the command adopts it
when its own list of trips is the same (`TripPrefetch.adopt`), else it is stopped and the
command starts its own. Anything this reading does not expect (another command, `--help`, an
unknown or a short option): no early reader, the command line goes on as it would have.
For the same calls glibc's malloc is told to keep freed memory (`keep_freed_memory`), and the
reader computes each trip's timeline, the estimation's first step, as well
(`timeline_preparer`), while this process is still importing.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# `roadgrade estimate`'s options that take a value, and the root command's flags (before the
# command's name). tests/test_cli_entry.py checks them against the commands' definitions.
ESTIMATE_VALUE_OPTIONS = frozenset(
    {"--out", "--roads", "--dem", "--individual", "--config", "--param", "--method"}
)
ROOT_FLAGS = frozenset({"--debug"})


@dataclass(frozen=True)
class EstimateCall:
    """A plain `roadgrade estimate` call as the command will read it: its trip files
    (``str(Path(arg))``, in order) and what decides its parameters."""

    trips: list[str]
    config: str | None = None
    params: tuple[str, ...] = ()
    method: str | None = None

    def overrides(self) -> list[str]:
        """The parameter overrides, as `roadgrade estimate` builds them."""
        extra = [f"aggregation.method={self.method}"] if self.method else []
        return [*self.params, *extra]


def parse_estimate_call(argv: list[str]) -> EstimateCall | None:
    """`argv` (without the program's name) read as `roadgrade estimate` reads it; None where
    it is not a plain `estimate` call with at least one trip."""
    i = 0
    while i < len(argv) and argv[i] in ROOT_FLAGS:
        i += 1
    if i >= len(argv) or argv[i] != "estimate":
        return None
    rest = argv[i + 1 :]
    trips: list[str] = []
    values: dict[str, list[str]] = {}
    j = 0
    only_arguments = False
    while j < len(rest):
        arg = rest[j]
        if only_arguments or arg == "-" or not arg.startswith("-"):
            trips.append(str(Path(arg)))
        elif arg == "--":
            only_arguments = True
        elif arg in ESTIMATE_VALUE_OPTIONS:
            j += 1  # the option's value
            if j >= len(rest):
                return None
            values.setdefault(arg, []).append(rest[j])
        elif arg.startswith("--") and arg.split("=", 1)[0] in ESTIMATE_VALUE_OPTIONS:
            name, value = arg.split("=", 1)
            values.setdefault(name, []).append(value)
        else:
            return None  # --help, an unknown or a short option: the command line decides
        j += 1
    if not trips:
        return None
    # a single-valued option given twice: click keeps the last
    config = values.get("--config", [None])[-1]
    method = values.get("--method", [None])[-1]
    return EstimateCall(trips, config, tuple(values.get("--param", [])), method)


def estimate_trip_args(argv: list[str]) -> list[str] | None:
    """The trip files `roadgrade estimate` will get from `argv`, or None (`parse_estimate_call`)."""
    call = parse_estimate_call(argv)
    return call.trips if call is not None else None


def timeline_preparer(call: EstimateCall) -> Callable[[Any], Any]:
    """For the trip reader process: each trip's timeline (`build_timeline`, the estimation's
    first step) computed there, beside this process's imports, as ``(PreprocessParams,
    Timeline)``; `run_batch` uses it where the command's parameters are the same. The
    estimation's modules are imported in the reader only when it gets there (numpy and the
    filters: no scipy)."""

    def prepare(trip: Any) -> Any:
        from app.estimation.config import load_params
        from app.estimation.preprocess import build_timeline

        config = Path(call.config) if call.config is not None else None
        preprocess = load_params(config, call.overrides()).preprocess
        return preprocess, build_timeline(trip, preprocess)

    return prepare


# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3


def keep_freed_memory() -> bool:
    """Ask glibc's malloc to serve blocks up to 256 MiB from its heap and to keep up to 1 GiB
    of freed memory (`mallopt`), for a short batch process: an hour of 200 Hz samples makes
    and frees thousands of arrays of 1-30 MB, which malloc otherwise maps fresh from the
    kernel each time (and the kernel zeroes each page on its first touch), 5 % of
    `roadgrade estimate`'s time. False where the C library has no mallopt (not glibc)."""
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (AttributeError, OSError):
        return False
    ok = mallopt(_M_MMAP_THRESHOLD, 256 << 20) == 1
    return mallopt(_M_TRIM_THRESHOLD, 1 << 30) == 1 and ok


def _start_estimate_reader(argv: list[str]) -> None:
    call = parse_estimate_call(argv)
    if call is None:
        return
    keep_freed_memory()  # before the fork: the reader too
    from app.trips.reader import start_early  # nothing heavy: it forks before numpy imports

    start_early(call.trips, prepare=timeline_preparer(call))


def main() -> None:
    """Start `roadgrade estimate`'s trip reader where it applies, then the command line."""
    _start_estimate_reader(sys.argv[1:])
    from app.cli import main as cli_main

    cli_main()


if __name__ == "__main__":  # pragma: no cover - `python -m app.entry`
    main()
