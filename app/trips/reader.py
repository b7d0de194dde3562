"""The trip reader process: a child forked to read, gunzip and parse trip files in turn and hand
each `Trip` (or its `TripError`) back over a socket, one trip ahead (`TripPrefetch` is the
other end).

This module imports nothing heavy, so that it can fork before the parent imports numpy
(`start_early`, from the console script, app.entry): the child reads and gunzips its first file
(both release the GIL) while a thread imports the parser's modules (numpy, the validation),
where a child forked after those imports would do one after the other.

The reader sends each message after the parent has asked for it (`GO`, from the second on), so
it holds at most the one trip it parsed ahead. A message: the header (`HEADER`: the pickle's
length, the number of out-of-band buffers, whether they come in a memory file), the buffers'
sizes, the pickle (protocol 5, its arrays' buffers out of band), then the buffers: in an
anonymous memory file (memfd) whose descriptor goes along with the header (SCM_RIGHTS), which
the parent maps instead of copying, or in the stream where there is no memfd.
"""

from __future__ import annotations

import atexit
import contextlib
import importlib
import os
import pickle
import signal
import socket
import struct
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from app.trips.files import DEFAULT_LIMITS, TripError, TripLimits, read_trip_file

# What a reader may compute from each `Trip` it parsed, to send along with it (e.g. the
# estimation's timeline, app.entry); its failure sends None instead.
Prepare = Callable[[Any], Any]

HEADER = struct.Struct("<QIB")
# the parent's word for "send the next one"
GO = b"\x01"


def fork_available() -> bool:
    """A reader process can be forked safely here: Linux, and no thread but the caller's
    (a fork copies locks that other threads might hold)."""
    return sys.platform == "linux" and hasattr(os, "fork") and threading.active_count() == 1


def _memfd() -> int:
    """An anonymous memory file (Linux memfd), or -1 where there is none."""
    try:
        return os.memfd_create("roadgrade-trip", os.MFD_CLOEXEC)
    except (AttributeError, OSError):
        return -1


def start(
    paths: Sequence[str], limits: TripLimits = DEFAULT_LIMITS, prepare: Prepare | None = None
) -> tuple[int, socket.socket]:
    """Fork the reader for `paths` (call only where `fork_available()`); the child's pid and
    this end of its socket. `prepare`: computed in the child from each parsed trip and sent
    with it."""
    parent, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:  # the child: never returns
        code = 1
        try:
            parent.close()
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            _serve(child, list(paths), limits, prepare)
            code = 0
        finally:
            os._exit(code)
    child.close()
    return pid, parent


def _in_place(path: str, work: Callable[[], Any]) -> Any:
    """`work()`, or the `TripError` reported in the trip's place when it fails."""
    try:
        return work()
    except TripError as exc:
        return exc
    except Exception as exc:  # reported in the trip's place
        return TripError("file", f"cannot read {path}: {exc}")


def read_or_error(path: str, limits: TripLimits) -> bytes | TripError:
    """A trip file's document bytes (`read_trip_file`), or the `TripError` in their place."""
    result: bytes | TripError = _in_place(path, lambda: read_trip_file(path, limits))
    return result


def _parse_bytes(data: bytes, limits: TripLimits) -> Any:
    from app.trips.parse import parse_trip_bytes

    return parse_trip_bytes(data, limits)


def _parse(data: bytes | TripError, path: str, limits: TripLimits) -> Any:
    """The `Trip` of a document's bytes, or the `TripError` that rejects it."""
    if isinstance(data, TripError):
        return data
    return _in_place(path, lambda: _parse_bytes(data, limits))


def _prepared(prepare: Prepare | None, trip: Any) -> Any:
    if prepare is None:
        return None
    try:
        return prepare(trip)
    except Exception:  # the parent computes it itself
        return None


def _serve(
    sock: socket.socket, paths: list[str], limits: TripLimits, prepare: Prepare | None = None
) -> None:
    """The reader's loop (in the child)."""
    importer = threading.Thread(
        target=importlib.import_module, args=("app.trips.parse",), name="trip-parser-import"
    )
    importer.start()  # while the first file is read and gunzipped
    with sock:
        for i, path in enumerate(paths):
            data = read_or_error(path, limits)
            if i == 0:
                importer.join()
            got = _parse(data, path, limits)
            del data
            if isinstance(got, TripError):
                message: tuple[object, ...] = ("error", path, got.field, got.message)
            else:
                message = ("trip", path, got, _prepared(prepare, got))
            # one trip ahead: the next is sent once the parent is done with the one before
            # (its `GO`), else a batch's trips would pile up in memory files faster than they
            # are estimated
            if i > 0 and sock.recv(1) != GO:
                return  # the parent is gone
            _send(sock, message)


def _send(sock: socket.socket, message: tuple[object, ...]) -> None:
    buffers: list[pickle.PickleBuffer] = []
    blob = pickle.dumps(message, protocol=5, buffer_callback=buffers.append)
    raws = [b.raw() for b in buffers]
    sizes = [r.nbytes for r in raws]
    memfd = _memfd() if raws else -1
    if memfd >= 0:
        with os.fdopen(memfd, "wb", closefd=False) as f:
            for r in raws:
                f.write(r)
    head = HEADER.pack(len(blob), len(sizes), int(memfd >= 0))
    head += struct.pack(f"<{len(sizes)}Q", *sizes)
    if memfd >= 0:
        socket.send_fds(sock, [head], [memfd])
        os.close(memfd)
    else:
        sock.sendall(head)
    sock.sendall(blob)
    if memfd < 0:
        for r in raws:
            sock.sendall(r)


# --- started before it is asked for ---------------------------------------------------------

_early: tuple[list[str], int, socket.socket] | None = None


def start_early(paths: Sequence[str | Path], prepare: Prepare | None = None) -> None:
    """Fork a reader for `paths` now, for `take_early` to hand over later; nothing where no
    reader can be forked. One never taken is stopped at exit."""
    global _early
    if _early is not None or not paths or not fork_available():
        return
    names = [str(p) for p in paths]
    pid, sock = start(names, prepare=prepare)
    _early = (names, pid, sock)
    atexit.register(_drop_early)


def take_early(paths: Sequence[str | Path]) -> tuple[int, socket.socket] | None:
    """The reader `start_early` forked, if it reads exactly `paths` (in that order); else
    None, and that reader, if any, is stopped."""
    global _early
    early, _early = _early, None
    if early is None:
        return None
    names, pid, sock = early
    if names == [str(p) for p in paths]:
        return pid, sock
    stop(pid, sock)
    return None


def early_pid() -> int:
    """The pid of a reader started early and not yet taken, else 0."""
    return _early[1] if _early is not None else 0


def _drop_early() -> None:
    global _early
    early, _early = _early, None
    if early is not None:
        stop(early[1], early[2])


def stop(pid: int, sock: socket.socket | None) -> None:
    """Stop a reader (it may have finished) and reap it."""
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGTERM)
    with contextlib.suppress(ChildProcessError):
        os.waitpid(pid, 0)
    if sock is not None:
        sock.close()
