"""Trip files read ahead in a background thread, for batches (`roadgrade estimate`).

Reading a file and gunzipping it release the GIL, so a thread doing both for the next trip
overlaps the work of the main thread: the estimation modules' imports before the first trip,
the previous trip's estimation after it. Only the bytes are read ahead (JSON parsing holds the
GIL and would only take turns with the main thread); at most `ahead` documents wait in memory.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Sequence
from pathlib import Path

from app.trips.parse import DEFAULT_LIMITS, TripError, TripLimits, read_trip_file

_DONE = object()


class TripPrefetch:
    """Iterate ``(path, bytes or TripError)`` over `paths` in order, each file read (and
    gunzipped) by `read_trip_file` in one daemon thread started at construction.

    A file that cannot be read gives its `TripError` in its place; the iteration goes on.
    Iterate once. `close()` (or leaving a ``with`` block) stops the thread after the file it
    is reading.
    """

    def __init__(
        self,
        paths: Sequence[str | Path],
        limits: TripLimits = DEFAULT_LIMITS,
        ahead: int = 1,
    ) -> None:
        self.paths = [str(p) for p in paths]
        self._queue: queue.Queue[object] = queue.Queue(maxsize=max(1, ahead))
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._run, args=(limits,), name="trip-prefetch", daemon=True
        )
        self._thread.start()

    def _run(self, limits: TripLimits) -> None:
        for path in self.paths:
            if self._stop.is_set():
                return
            got: bytes | TripError
            try:
                got = read_trip_file(path, limits)
            except TripError as exc:
                got = exc
            except Exception as exc:  # reported in the trip's place
                got = TripError("file", f"cannot read {path}: {exc}")
            if not self._put((path, got)):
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

    def __iter__(self) -> TripPrefetch:
        return self

    def __next__(self) -> tuple[str, bytes | TripError]:
        # A method, not a generator: no frame keeps the last document alive while the caller
        # works on it.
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

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def __enter__(self) -> TripPrefetch:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
