"""How work is enqueued: by task name, to Celery (production) or to an in-process worker.

The API holds a `TaskQueue` and never imports the Celery worker module. `InProcessWorker` is the
embedded default's worker: background threads running the job table's handlers
(app.processing.jobs) with their own sessions, plus a periodic loop that runs the table's
periodic jobs on their periods (the aggregation of dirty segments, the push finaliser, the
sweeper, the retention job).
"""

from __future__ import annotations

import logging
import queue as queue_mod
import threading
from typing import Any, Protocol

from app.processing.context import ProcessingContext
from app.processing.jobs import SWEEP, job_table, periodic_jobs
from app.settings import ScheduleSettings, WorkerSettings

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
    def from_settings(cls, worker: WorkerSettings) -> CeleryTaskQueue:
        if not worker.redis_url:
            raise ValueError("publishing to Celery needs ROADGRADE_REDIS_URL")
        return cls(worker.redis_url, visibility_timeout_s=worker.resolved_visibility_timeout_s)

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
    """Background threads consuming an in-memory queue, plus a loop for the periodic jobs.

    Nothing is lost when the process stops: every trip's state is in the database, and `start()`
    requeues whatever a previous run left queued. A failed run is logged and not retried here:
    the sweeper requeues what it left behind.
    """

    def __init__(self, ctx: ProcessingContext, schedule: ScheduleSettings, *, threads: int) -> None:
        self.ctx = ctx
        self._jobs = job_table()
        self._periods = {job.name: job.period_s(schedule) or 0.0 for job in periodic_jobs()}
        self._queue: queue_mod.Queue[Any] = queue_mod.Queue()
        self._threads_n = threads
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._busy = 0
        self._busy_lock = threading.Lock()

    def send(self, name: str, **kwargs: Any) -> None:
        if name not in self._jobs:
            raise ValueError(f"unknown task {name!r}")
        self._queue.put((name, kwargs))

    @property
    def pending(self) -> int:
        with self._busy_lock:
            return self._queue.qsize() + self._busy

    def start(self) -> None:
        from app.estimation import filters

        # a long-lived process: scipy.signal's import paid once, its compiled recursions per trip
        filters.use_compiled_filters()
        for i in range(self._threads_n):
            t = threading.Thread(target=self._consume, name=f"roadgrade-worker-{i}", daemon=True)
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

    def _run(self, name: str, kwargs: dict[str, Any]) -> None:
        try:
            self._jobs[name].run(self.ctx, self, **kwargs)
        except Exception:
            log.exception("in-process task %s %s failed", name, kwargs)

    def _consume(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            with self._busy_lock:
                self._busy += 1
            try:
                self._run(*item)
            finally:
                with self._busy_lock:
                    self._busy -= 1

    def _periodic(self) -> None:
        # Each periodic job first runs one period after the start, then every period; the jobs
        # due at the same tick run in the table's order, in this thread.
        due = dict(self._periods)
        tick = min(1.0, *self._periods.values())
        elapsed = 0.0
        while not self._stop.wait(tick):
            elapsed += tick
            for name, period_s in self._periods.items():
                if elapsed >= due[name]:
                    due[name] = elapsed + period_s
                    self._run(name, {})
