"""Trip files read ahead of the estimation, for batches (`roadgrade estimate`).

Two ways, the same iteration:

- **A reader process** (`parse=True`, on Linux, when the caller has no other thread yet): one
  child forked at construction (`app.trips.reader`) reads, gunzips and parses
  (`parse_trip_bytes`) every file in turn and hands each `Trip` back through a socket,
  pickled, its arrays in a memory file. JSON parsing holds the GIL, so only
  another process can parse while this one works: before the first trip, while the estimation
  modules import; after it, the next trip while this one is estimated (a batch keeps both
  cores busy). The reader waits for each message to be taken, so it is one trip ahead.
- **A reader thread** (otherwise): the file read and the gunzip, which release the GIL, run
  in a daemon thread; the caller parses the bytes.

A file that cannot be read or parsed gives its `TripError` in its place; the iteration goes
on. Nothing is lost: a reader that dies raises `RuntimeError` naming the file it was on.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import pickle
import queue
import signal
import socket
import struct
import threading
from collections.abc import Sequence
from pathlib import Path

from app.trips import reader
from app.trips.files import DEFAULT_LIMITS, TripError, TripLimits
from app.trips.model import Trip
from app.trips.reader import fork_available

__all__ = ["TripPrefetch", "fork_available"]

_DONE = object()

Item = tuple[str, bytes | Trip | TripError]


class TripPrefetch:
    """Iterate ``(path, Trip | bytes | TripError)`` over `paths` in order.

    parse : hand back parsed `Trip`s, from a reader process when `fork_available()`; else
        (and with ``parse=False``) the documents' bytes, read and gunzipped by a thread, for
        the caller to parse.
    ahead : documents the thread may hold ready (the process is one ahead).
    prepare : computed by the reader process from each trip it parsed, sent along with it
        (`take_prepared`); not run without a reader process.

    Iterate once. `close()` (or leaving a ``with`` block) stops the reader.

    `adopt` hands over the reader `app.trips.reader.start_early` started before the caller
    knew it would want one (the console script, `app.entry`, before the command line's
    imports) to the caller that asks for the same files.
    """

    def __init__(
        self,
        paths: Sequence[str | Path],
        limits: TripLimits = DEFAULT_LIMITS,
        ahead: int = 1,
        parse: bool = False,
        prepare: reader.Prepare | None = None,
    ) -> None:
        self._sock: socket.socket | None
        self._thread: threading.Thread | None
        self._attach(paths, limits, 0, None)
        if parse and fork_available() and self.paths:
            self._pid, self._sock = reader.start(self.paths, limits, prepare)
        else:
            self._queue: queue.Queue[object] = queue.Queue(maxsize=max(1, ahead))
            self._stop = threading.Event()
            self._thread = threading.Thread(
                target=self._run, args=(limits,), name="trip-prefetch", daemon=True
            )
            self._thread.start()

    @classmethod
    def adopt(cls, paths: Sequence[str | Path]) -> TripPrefetch | None:
        """A `TripPrefetch` over the reader `start_early` started, if it reads exactly `paths`
        (in that order); else None, and that reader, if any, is stopped."""
        taken = reader.take_early(paths)
        if taken is None:
            return None
        prefetch = cls.__new__(cls)
        prefetch._attach(paths, DEFAULT_LIMITS, *taken)
        return prefetch

    def _attach(
        self,
        paths: Sequence[str | Path],
        limits: TripLimits,
        pid: int,
        sock: socket.socket | None,
    ) -> None:
        self.paths = [str(p) for p in paths]
        self._limits = limits
        self._pid = pid
        self._sock = sock
        self._next = 0  # index of the next path expected from the reader process
        self._finished = False
        self._thread = None
        self._prepared: object = None

    def take_prepared(self) -> object:
        """What the reader process computed from the trip just handed out (its `prepare`),
        once; None when nothing was."""
        got, self._prepared = self._prepared, None
        return got

    @property
    def in_process(self) -> bool:
        """True when a reader process parses the trips."""
        return self._pid > 0

    # --- the reader process ------------------------------------------------------------------

    def _read_exact(self, n: int) -> bytearray | None:
        assert self._sock is not None
        buf = bytearray(n)
        view = memoryview(buf)
        got = 0
        while got < n:
            k = self._sock.recv_into(view[got:])
            if k == 0:
                return None
            got += k
        return buf

    def _receive(self) -> tuple[object, ...] | None:
        """One message from the reader, its arrays mapped from the memory file it sent; None
        when the reader is gone."""
        try:
            return self._receive_message()
        except (ConnectionError, EOFError):  # a reader killed with our word unread: a reset
            return None

    def _receive_message(self) -> tuple[object, ...] | None:
        assert self._sock is not None
        first, fds, _, _ = socket.recv_fds(self._sock, reader.HEADER.size, 1)
        if not first:
            return None
        rest = self._read_exact(reader.HEADER.size - len(first))
        if rest is None:
            return None
        blob_len, n_buffers, mapped = reader.HEADER.unpack(bytes(first) + bytes(rest))
        sizes_raw = self._read_exact(8 * n_buffers)
        blob = self._read_exact(blob_len)
        if sizes_raw is None or blob is None or (mapped and not fds):
            return None
        sizes = struct.unpack(f"<{n_buffers}Q", sizes_raw)
        total = sum(sizes)
        if mapped:
            try:
                # private and writable: the arrays may be changed in place, the file is not
                memory = memoryview(
                    mmap.mmap(fds[0], total, flags=mmap.MAP_PRIVATE) if total else bytearray(0)
                )
            finally:
                for fd in fds:
                    os.close(fd)
        else:
            data = self._read_exact(total)
            if data is None:
                return None
            memory = memoryview(data)
        views, at = [], 0
        for n in sizes:
            views.append(memory[at : at + n])
            at += n
        message: tuple[object, ...] = pickle.loads(blob, buffers=views)
        return message

    def _next_from_process(self) -> Item:
        if self._next >= len(self.paths):
            self._finished = True
            self._reap()
            raise StopIteration
        path = self.paths[self._next]
        message = self._ask() if self._next > 0 else self._receive()
        if message is None:
            status = self._reap()
            raise RuntimeError(f"the trip reader process ended early ({status}) on {path}")
        self._next += 1
        name = str(message[1])
        if message[0] == "error":
            return name, TripError(str(message[2]), str(message[3]))
        trip = message[2]
        assert isinstance(trip, Trip)
        self._prepared = message[3]
        return name, trip

    def _ask(self) -> tuple[object, ...] | None:
        """The next message, asked for (`reader.GO`: done with the one before)."""
        assert self._sock is not None
        try:
            self._sock.sendall(reader.GO)
        except OSError:  # the reader is gone
            return None
        return self._receive()

    def _reap(self) -> str:
        if self._pid <= 0:
            return "not running"
        try:
            _, status = os.waitpid(self._pid, 0)
        except ChildProcessError:
            return "already reaped"
        finally:
            self._pid = -1
        if os.WIFSIGNALED(status):
            return f"killed by signal {os.WTERMSIG(status)}"
        return f"exit code {os.waitstatus_to_exitcode(status)}"

    # --- the reader thread -------------------------------------------------------------------

    def _run(self, limits: TripLimits) -> None:
        for path in self.paths:
            if self._stop.is_set():
                return
            if not self._put((path, reader.read_or_error(path, limits))):
                return
        self._put(_DONE)

    def _put(self, item: object) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _next_from_thread(self) -> Item:
        assert self._thread is not None
        while True:
            try:
                item = self._queue.get(timeout=0.5)
            except queue.Empty:
                if self._thread.is_alive() or not self._queue.empty():
                    continue
                raise RuntimeError("the trip prefetch thread ended early") from None
            if item is _DONE:
                self._queue.put(_DONE)  # iterating again stops again
                raise StopIteration
            return item  # type: ignore[return-value]

    # --- both --------------------------------------------------------------------------------

    def __iter__(self) -> TripPrefetch:
        return self

    def __next__(self) -> Item:
        # A method, not a generator: no frame keeps the last document alive while the caller
        # works on it.
        if self._thread is None:
            if self._finished or self._pid < 0:
                raise StopIteration
            return self._next_from_process()
        return self._next_from_thread()

    def close(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=5.0)
            return
        if self._pid > 0:
            if self._next < len(self.paths):  # stopped early: the reader is not needed
                with contextlib.suppress(ProcessLookupError):
                    os.kill(self._pid, signal.SIGTERM)
            self._reap()
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> TripPrefetch:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if getattr(self, "_pid", 0) > 0 or getattr(self, "_sock", None) is not None:
            self.close()
