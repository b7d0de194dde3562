"""Real Celery worker processes on the real Redis and PostGIS, fed through the HTTP API.

The SIGKILL-mid-task test (a new worker still processes the trip exactly once, and the
aggregates equal a run without the kill) is in test_svc_faults.py.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from .conftest import LiveServer, World

pytestmark = [
    pytest.mark.redis,
    pytest.mark.celery,
    pytest.mark.postgis,
    pytest.mark.slow,
    pytest.mark.timeout(400),
]

PROJECT_ROOT = Path(__file__).resolve().parents[2]
GZIP = {"Content-Type": "application/json", "Content-Encoding": "gzip"}


class Worker:
    def __init__(self, proc: subprocess.Popen[bytes], log_path: Path) -> None:
        self.proc = proc
        self.log_path = log_path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def kill(self) -> None:
        """SIGKILL the worker's whole process group (main process and pool children)."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.kill()


@pytest.fixture
def worker_env(pg_clean_url: str, redis_clean_url: str, small_world: World) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROADGRADE_")}
    env.update(
        ROADGRADE_DATABASE_URL=pg_clean_url,
        ROADGRADE_REDIS_URL=redis_clean_url,
        ROADGRADE_DEM=str(small_world.dem_path),
        ROADGRADE_MIN_DEVICES="1",
        ROADGRADE_TASK_TIME_LIMIT_S="10",  # leases of 15 s
        ROADGRADE_VISIBILITY_TIMEOUT_S="20",
        ROADGRADE_AGGREGATION_INTERVAL_S="2",
        ROADGRADE_SWEEP_INTERVAL_S="1",
        ROADGRADE_SWEEP_AGE_S="30",
        PYTHONPATH=str(PROJECT_ROOT),
    )
    return env


@pytest.fixture
def start_worker(worker_env: dict[str, str], tmp_path: Path) -> Iterator[Callable[..., Worker]]:
    workers: list[Worker] = []

    def start(name: str = "w1", beat: bool = True) -> Worker:
        log_path = tmp_path / f"celery-{name}.log"
        cmd = [
            sys.executable,
            "-m",
            "celery",
            "-A",
            "workers.celery_app",
            "worker",
            "--loglevel=INFO",
            "--concurrency=1",
            "--pool=prefork",
            "-n",
            f"{name}@%h",
            "--without-gossip",
            "--without-mingle",
        ]
        if beat:
            cmd += ["-B", "-s", str(tmp_path / f"beat-{name}")]
        fh = log_path.open("wb")
        proc = subprocess.Popen(
            cmd,
            cwd=PROJECT_ROOT,
            env=worker_env,
            stdout=fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        w = Worker(proc, log_path)
        workers.append(w)
        deadline = time.monotonic() + 60
        while "ready." not in w.log():
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"celery worker did not start:\n{w.log()[-3000:]}")
            time.sleep(0.2)
        return w

    yield start
    for w in workers:
        w.stop()


@pytest.fixture
def celery_api(server_factory: Callable[..., LiveServer], worker_env: dict[str, str]) -> LiveServer:
    return server_factory(
        worker_env["ROADGRADE_DATABASE_URL"],
        worker="celery",
        redis_url=worker_env["ROADGRADE_REDIS_URL"],
        min_devices=1,
    )


def upload_world(api: LiveServer, world: World, n: int | None = None) -> list[str]:
    with api.operator as op:
        r = op.post(
            "/v1/admin/roads",
            content=world.roads_bytes,
            headers={"Content-Type": "application/geo+json"},
        )
        assert r.status_code == 201, r.text
    tokens: dict[str, str] = {}
    ids = []
    for path in world.trip_paths[:n]:
        trip_id = path.name.split(".")[0]
        phone = world.device_of[trip_id]
        if phone not in tokens:
            tokens[phone] = api.new_device(phone)[1]
        with api.client(tokens[phone]) as dev:
            r = dev.post("/v1/trips", content=path.read_bytes(), headers=GZIP)
            assert r.status_code == 202, r.text
            ids.append(r.json()["trip_id"])
    return ids


def wait_for(
    predicate: Callable[[], Any],
    timeout_s: float,
    what: str,
    worker: Worker,
    poll_s: float = 0.2,
) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll_s)
    raise AssertionError(f"timed out waiting for {what}; worker log:\n{worker.log()[-4000:]}")


def trip_status(op: httpx.Client, trip_id: str) -> dict[str, Any]:
    r = op.get(f"/v1/trips/{trip_id}")
    assert r.status_code == 200
    return dict(r.json())


def test_worker_processes_uploads_then_beat_aggregates(
    celery_api: LiveServer, start_worker: Callable[..., Worker], small_world: World
) -> None:
    worker = start_worker()
    ids = upload_world(celery_api, small_world, n=2)
    with celery_api.operator as op:
        for trip_id in ids:
            wait_for(
                lambda t=trip_id: trip_status(op, t)["status"] == "processed",
                120,
                f"{trip_id} processed",
                worker,
            )
        # beat's periodic aggregation of dirty segments publishes them
        stats = wait_for(
            lambda: (
                (s := op.get("/v1/admin/stats").json())["published_segments"] > 0
                and s["dirty_segments"] == 0
                and s["estimates"] == s["published_segments"]
                and s
            ),
            60,
            "periodic aggregation",
            worker,
        )
        assert stats["trips"]["processed"] == 2
        # an operator's job through the worker: queued -> running -> succeeded
        job = op.post("/v1/admin/aggregations").json()
        done = wait_for(
            lambda: (
                (j := op.get(f"/v1/admin/aggregations/{job['job_id']}").json())["status"]
                in ("succeeded", "failed")
                and j
            ),
            60,
            "aggregation job",
            worker,
        )
        assert done["status"] == "succeeded" and done["n_done"] == done["n_segments"] > 0
        # nothing changed since the periodic run: no estimate was rewritten
        assert done["n_updated"] == 0
    assert "roadgrade.process_trip" in worker.log()
