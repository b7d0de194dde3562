"""How work is enqueued: by task name, to Celery (production) or to an in-process worker.

The API holds a `TaskQueue` and never imports the Celery worker module. `InProcessWorker` is the
embedded default's worker: background threads running the same app.processing functions as the
Celery tasks, with their own sessions, plus a periodic loop for the aggregation of dirty
segments, the sweeper and the finaliser of Sensor Logger push sessions.
"""

from __future__ import annotations

import logging
import queue as queue_mod
import threading
from collections.abc import Callable
from typing import Any, Protocol

from app.processing import aggregation, push, retention, sweep, trips
from app.processing.context import ProcessingContext
from app.processing.names import AGGREGATE_DIRTY, AGGREGATE_SEGMENTS, PROCESS_TRIP, SWEEP

log = logging.getLogger(__name__)


class TaskQueue(Protocol):
    def send(self, name: str, **kwargs: Any) -> None: ...

    def start(self) -> None: ...

    def stop(self) -> None: ...


class NullQueue:
    """Enqueues nothing: for an API whose trips are picked up by a separate sweeper/worker."""

    def send(self, name: str, **kwargs: Any) -> None:
        log.debug("not enqueued (worker=none): %s %s", name, kwargs)

    def start(self) -> None:
        pass

    def stop(self) -> None:
        pass


class CeleryTaskQueue:
    """Publishes tasks by name with `send_task`; needs no import of the task code."""

    def __init__(self, broker_url: str, *, visibility_timeout_s: int) -> None:
        from celery import Celery

        self._app = Celery("roadgrade-producer", broker=broker_url, set_as_current=False)
        self._app.conf.update(
            broker_transport_options={"visibility_timeout": visibility_timeout_s},
            broker_connection_retry_on_startup=True,
            task_serializer="json",
        )

    @classmethod
    def from_app(cls, app: Any) -> CeleryTaskQueue:
        q = cls.__new__(cls)
        q._app = app
        return q

    def send(self, name: str, **kwargs: Any) -> None:
        self._app.send_task(name, kwargs=kwargs)

    def start(self) -> None:
        pass

    def stop(self) -> None:
        self._app.close()


_STOP = object()


class InProcessWorker:
    """Background threads consuming an in-memory queue, plus a periodic aggregation/sweep loop.

    Nothing is lost when the process stops: every trip's state is in the database, and `start()`
    requeues whatever a previous run left queued.
    """

    def __init__(
        self,
        ctx: ProcessingContext,
        *,
        threads: int = 1,
        aggregation_interval_s: float = 60.0,
        sweep_interval_s: float = 60.0,
        retention_interval_s: float = 3600.0,
    ) -> None:
        self.ctx = ctx
        self._queue: queue_mod.Queue[Any] = queue_mod.Queue()
        self._threads_n = threads
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._aggregation_interval_s = aggregation_interval_s
        self._sweep_interval_s = sweep_interval_s
        self._retention_interval_s = retention_interval_s
        self._busy = 0
        self._busy_lock = threading.Lock()
        self._handlers: dict[str, Callable[..., Any]] = {
            PROCESS_TRIP: lambda **kw: trips.process_trip(ctx, **kw),
            AGGREGATE_SEGMENTS: lambda job_id, **kw: aggregation.run_job(ctx, job_id),
            AGGREGATE_DIRTY: lambda **kw: aggregation.aggregate_dirty(ctx),
            SWEEP: lambda **kw: sweep.sweep(ctx, self, **kw),
            push.FINALISE_PUSH_SESSIONS: lambda **kw: push.finalise_push_sessions(ctx, self),
            retention.PURGE_RAW_TRIPS: lambda **kw: retention.purge_raw_trips(ctx),
        }

    def send(self, name: str, **kwargs: Any) -> None:
        if name not in self._handlers:
            raise ValueError(f"unknown task {name!r}")
        self._queue.put((name, kwargs))

    @property
    def pending(self) -> int:
        with self._busy_lock:
            return self._queue.qsize() + self._busy

    def start(self) -> None:
        for i in range(self._threads_n):
            t = threading.Thread(target=self._run, name=f"roadgrade-worker-{i}", daemon=True)
            t.start()
            self._threads.append(t)
        t = threading.Thread(target=self._periodic, name="roadgrade-periodic", daemon=True)
        t.start()
        self._threads.append(t)
        # The in-memory queue of a previous run is gone: requeue everything still queued.
        self.send(SWEEP, queued_age_s=0.0)

    def stop(self, timeout_s: float = 30.0) -> None:
        self._stop.set()
        for _ in range(self._threads_n):
            self._queue.put(_STOP)
        for t in self._threads:
            t.join(timeout_s)
        self._threads.clear()

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            name, kwargs = item
            with self._busy_lock:
                self._busy += 1
            try:
                self._handlers[name](**kwargs)
            except Exception:
                log.exception("in-process task %s %s failed", name, kwargs)
            finally:
                with self._busy_lock:
                    self._busy -= 1

    def _periodic(self) -> None:
        next_agg = self._aggregation_interval_s
        next_sweep = self._sweep_interval_s
        next_retention = self._retention_interval_s
        elapsed = 0.0
        tick = min(
            1.0, self._aggregation_interval_s, self._sweep_interval_s, self._retention_interval_s
        )
        while not self._stop.wait(tick):
            elapsed += tick
            try:
                if elapsed >= next_agg:
                    next_agg = elapsed + self._aggregation_interval_s
                    aggregation.aggregate_dirty(self.ctx)
                if elapsed >= next_sweep:
                    next_sweep = elapsed + self._sweep_interval_s
                    self._finalise_push_sessions()
                    sweep.sweep(self.ctx, self)
                if elapsed >= next_retention:
                    next_retention = elapsed + self._retention_interval_s
                    retention.purge_raw_trips(self.ctx)
            except Exception:
                log.exception("periodic aggregation/sweep failed")

    def _finalise_push_sessions(self) -> None:
        # Sensor Logger push sessions that fell silent become trips; a failure here must not
        # stop the sweep.
        try:
            push.finalise_push_sessions(self.ctx, self)
        except Exception:
            log.exception("periodic push-session finaliser failed")
