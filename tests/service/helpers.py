"""Helpers shared by the service tests (the fixtures built on them are in conftest.py).

Real processes and servers: Celery workers (`CeleryWorker`), a redis-server of a test's own
(`PrivateRedis`); the simulated world uploaded through the API (`upload_fleet`) or loaded
straight into the store (`load_world`); a street grid (`grid_roads`); raw SQL (`sql`).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import httpx
import numpy as np
import orjson
import pytest
import sqlalchemy as sa

from app.estimation.products import SegmentEstimate
from app.processing import aggregation
from app.processing.context import ProcessingContext
from app.processing.decode import decode_upload
from app.processing.roads import import_roads
from app.processing.trips import process_stored_trip
from app.processing.uploads import accept_trip
from app.store import Database, utcnow
from app.store import devices as store_devices
from app.trips.parse import TripLimits
from workers.launch import worker_command

if TYPE_CHECKING:
    from .conftest import LiveServer, World

PROJECT_ROOT = Path(__file__).resolve().parents[2]
JSON = {"Content-Type": "application/json"}
GZIP = {"Content-Type": "application/json", "Content-Encoding": "gzip"}


def sql(url: str, statement: str, **params: Any) -> list[Any]:
    engine = sa.create_engine(url)
    with engine.begin() as conn:
        result = conn.execute(sa.text(statement), params)
        rows = list(result) if result.returns_rows else []
    engine.dispose()
    return rows


def stored_trip(url: str, trip_id: str) -> tuple[Any, str, str]:
    """A stored trip's raw upload as kept: (raw_gzip, content_type, device_id)."""
    ((raw, media, device),) = sql(
        url, "SELECT raw_gzip, content_type, device_id FROM trips WHERE trip_id = :t", t=trip_id
    )
    return raw, media, device


def wait_until(
    predicate: Callable[[], Any], timeout_s: float, what: str, log: Callable[[], str]
) -> Any:
    """The first truthy value of `predicate` within `timeout_s`, else a failure with `log`."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}\n{log()[-4000:]}")


def wait_for_job(op: httpx.Client, job_id: str, log: Callable[[], str]) -> dict[str, Any]:
    """An aggregation job's final state (succeeded or failed), read through the API."""

    def final() -> dict[str, Any] | None:
        job = op.get(f"/v1/admin/aggregations/{job_id}").json()
        return dict(job) if job["status"] in ("succeeded", "failed") else None

    return dict(wait_until(final, 60, f"aggregation job {job_id}", log))


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# --- roads and the simulated world -------------------------------------------------------------


def grid_roads(n: int = 4, spacing_deg: float = 0.001, lon0: float = 7.40, lat0: float = 43.70):
    """An n x n street grid as GeoJSON (rows west-east, columns south-north)."""
    steps = [k * spacing_deg for k in range(n)]

    def road(road_id: str, coords: list[list[float]]) -> dict[str, Any]:
        geometry = {"type": "LineString", "coordinates": coords}
        return {"type": "Feature", "properties": {"id": road_id}, "geometry": geometry}

    feats = []
    for i, d in enumerate(steps):
        feats.append(road(f"row{i}", [[lon0 + e, lat0 + d] for e in steps]))
        feats.append(road(f"col{i}", [[lon0 + d, lat0 + e] for e in steps]))
    return {"type": "FeatureCollection", "features": feats}


def metre_estimate(
    segment_id: str,
    length_m: float,
    grade_deg: np.ndarray,
    anchors_deg: np.ndarray,
    *,
    spread_deg: float,
    n_obs: float,
    counts: tuple[int, int, int],
    source_weights: dict[str, float],
) -> SegmentEstimate:
    """A segment estimate to store as the aggregation would: one bin per metre of
    `grade_deg` (its first bin unknown), a constant spread and count; counts are (n_trips,
    n_sources, n_devices)."""
    grade = np.asarray(grade_deg, dtype=np.float32).copy()
    grade[0] = np.nan
    n = grade.size
    return SegmentEstimate(
        segment_id=segment_id,
        length_m=length_m,
        step_m=1.0,
        grade_deg=grade,
        spread_deg=np.full(n, spread_deg, dtype=np.float32),
        n_obs=np.full(n, n_obs, dtype=np.float32),
        anchors_deg=np.asarray(anchors_deg, dtype=np.float32),
        n_trips=counts[0],
        n_sources=counts[1],
        n_devices=counts[2],
        method="crh",
        source_weights=source_weights,
    )


def import_grid(srv: LiveServer, n: int) -> list[str]:
    """An n x n `grid_roads` imported through the API; its segment ids, sorted."""
    from app.store import segments as store_segments

    srv.import_roads(grid_roads(n))
    db = Database(srv.settings.store.resolved_database_url)
    with db.unit_of_work(write=False) as s:
        ids = store_segments.all_ids(s)
    db.dispose()
    return ids


def grade_of(k: int) -> float:
    """The constant grade (degrees) given to the k-th segment of a grid: -2.75 .. +3.25."""
    return float((k % 7) - 3) * 1.0 + 0.25


def constant_estimate(segment_id: str, length_m: float, grade_deg: float) -> SegmentEstimate:
    """A metre-binned estimate of one constant grade (spread 0.3 deg, 5 trips, 4 devices)."""
    n = int(np.ceil(length_m))
    return metre_estimate(
        segment_id,
        length_m,
        np.full(n, grade_deg),
        np.full(max(n // 2, 1), grade_deg),
        spread_deg=0.3,
        n_obs=4,
        counts=(5, 4, 4),
        source_weights={"a": 0.5, "b": 0.5},
    )


def save_estimates(
    url: str,
    estimate: Callable[[int, str, float], tuple[SegmentEstimate, int]],
    digest: str = "d",
) -> list[str]:
    """Store ``estimate(k, segment_id, length_m)`` -> (estimate, n_devices) for the k-th of
    every segment, in segment id order, in one transaction; the segment ids."""
    from app.store import segments as store_segments

    db = Database(url)
    with db.unit_of_work() as s:
        ids = store_segments.all_ids(s)
        for k, seg_id in enumerate(ids):
            seg = store_segments.get(s, seg_id)
            assert seg is not None
            est, n_devices = estimate(k, seg_id, seg.length_m)
            store_segments.save_estimate(
                s, est, n_devices=n_devices, version="v", digest=digest, now=utcnow()
            )
    db.dispose()
    return ids


def publish_constant_grades(db_url: str, grades: dict[str, float | None], hidden: set[str]) -> None:
    """Write a `constant_estimate` for each segment (None: no known bin) with 4 devices;
    `hidden` ones get 2 devices (below a k of 3)."""
    from app.store import segments as store_segments

    db = Database(db_url)
    with db.unit_of_work() as s:
        for seg_id, grade in grades.items():
            seg = store_segments.get(s, seg_id)
            assert seg is not None
            est = constant_estimate(seg_id, seg.length_m, np.nan if grade is None else grade)
            store_segments.save_estimate(
                s,
                est,
                n_devices=2 if seg_id in hidden else 4,
                version="v",
                digest="d",
                now=utcnow(),
            )
    db.dispose()


def world_bbox(world: World) -> str:
    coords = np.concatenate(
        [
            np.asarray(f["geometry"]["coordinates"], dtype=float).reshape(-1, 2)
            for f in orjson.loads(world.roads_bytes)["features"]
        ]
    )
    lo, hi = coords.min(axis=0) - 0.001, coords.max(axis=0) + 0.001
    return f"{lo[0]},{lo[1]},{hi[0]},{hi[1]}"


def upload_fleet(
    srv: LiveServer, world: World, n: int | None = None
) -> tuple[dict[str, str], list[str]]:
    """Roads imported, one registered device per simulated phone, the first `n` trips (all
    by default) uploaded through the API. Returns (phone -> token, trip ids)."""
    srv.import_roads(world.roads_bytes)
    tokens: dict[str, str] = {}
    ids = []
    for path in world.trip_paths[:n]:
        trip_id = path.name.split(".")[0]
        phone = world.device_of[trip_id]
        if phone not in tokens:
            tokens[phone] = srv.new_device(phone)[1]
        with srv.client(tokens[phone]) as dev:
            r = dev.post("/v1/trips", content=path.read_bytes(), headers=GZIP)
            assert r.status_code == 202, r.text
        ids.append(trip_id)
    return tokens, ids


def process_fleet(
    srv: LiveServer, world: World, *, n_processed: int | None = None, aggregate: bool = True
) -> tuple[dict[str, str], list[str]]:
    """`upload_fleet`, then the first `n_processed` trips (all by default) processed and the
    dirty segments aggregated in-process, by the code the Celery tasks run."""
    tokens, ids = upload_fleet(srv, world)
    ctx = ProcessingContext.from_settings(srv.settings)
    try:
        for trip_id in ids[:n_processed]:
            assert process_stored_trip(ctx, trip_id) == "processed", trip_id
        if aggregate:
            aggregation.aggregate_dirty(ctx)
    finally:
        ctx.close()
    return tokens, ids


def load_world(db: Database, world: World, n_trips: int | None = None) -> list[str]:
    """Roads imported, one registered device per simulated phone, trips accepted (queued),
    straight into the store."""
    import_roads(db, world.roads_bytes, "application/geo+json")
    devices: dict[str, str] = {}
    ids = []
    for path in world.trip_paths[:n_trips]:
        upload = decode_upload(path.read_bytes(), "application/json", "gzip", TripLimits())
        phone = upload.trip.device_id
        if phone not in devices:
            with db.unit_of_work() as s:
                devices[phone] = store_devices.create_device(s, phone, utcnow())[0].device_id
        accepted = accept_trip(db, devices[phone], upload, path.read_bytes())
        assert accepted.created
        ids.append(accepted.trip_id)
    return ids


def published(srv: LiveServer, world: World) -> dict[str, dict[str, Any]]:
    """segment_id -> its public Feature (with the profile), as any client sees it."""
    with srv.client() as anon:
        fc = anon.get("/v1/segments", params={"bbox": world_bbox(world), "limit": 1000}).json()
        return {f["id"]: anon.get(f"/v1/segments/{f['id']}").json() for f in fc["features"]}


def app_routes(routes: list[Any]) -> Iterator[Any]:
    """Every route of the app; newer FastAPI keeps included routers as branches (the routers
    here are included without an extra prefix, so their routes' paths are complete)."""
    for route in routes:
        inner = getattr(route, "original_router", None)
        if inner is not None:
            yield from app_routes(inner.routes)
        else:
            yield route


# --- Celery workers and a private Redis --------------------------------------------------------


class CeleryWorker:
    """`celery -A workers.celery_app worker` (with beat) as a process group of its own, on the
    settings the worker tests share (leases of 15 s, beat every 1-2 s)."""

    def __init__(self, proc: subprocess.Popen[bytes], log_path: Path) -> None:
        self.proc = proc
        self.log_path = log_path

    @classmethod
    def start(
        cls,
        tmp_path: Path,
        db_url: str,
        redis_url: str,
        world: World,
        name: str,
        *,
        beat: bool = True,
        **env_overrides: str,
    ) -> CeleryWorker:
        env = {k: v for k, v in os.environ.items() if not k.startswith("ROADGRADE_")}
        env.update(
            ROADGRADE_DATABASE_URL=db_url,
            ROADGRADE_REDIS_URL=redis_url,
            ROADGRADE_DEM=str(world.dem_path),
            ROADGRADE_MIN_DEVICES="1",
            ROADGRADE_TASK_TIME_LIMIT_S="10",  # leases of 15 s
            ROADGRADE_VISIBILITY_TIMEOUT_S="20",
            ROADGRADE_AGGREGATION_INTERVAL_S="2",
            ROADGRADE_SWEEP_INTERVAL_S="1",
            ROADGRADE_SWEEP_AGE_S="30",
            PYTHONPATH=str(PROJECT_ROOT),
        )
        env.update(env_overrides)
        log_path = tmp_path / f"celery-{name}.log"
        cmd = worker_command(name)
        if beat:
            cmd += ["-B", "-s", str(tmp_path / f"beat-{name}")]
        proc = subprocess.Popen(
            cmd,
            cwd=PROJECT_ROOT,
            env=env,
            stdout=log_path.open("wb"),
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        worker = cls(proc, log_path)
        deadline = time.monotonic() + 60
        while "ready." not in worker.log():
            if proc.poll() is not None or time.monotonic() > deadline:
                worker.stop()
                raise RuntimeError(f"celery worker did not start:\n{worker.log()[-3000:]}")
            time.sleep(0.2)
        return worker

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


class PrivateRedis:
    """A redis-server of this test's own (no persistence, like CI's) on a free port, stopped
    and started at will, so that stopping it disturbs nothing else."""

    def __init__(self, tmp_path: Path) -> None:
        binary = shutil.which("redis-server")
        if binary is None:
            pytest.fail("redis-server is not installed", pytrace=False)
        self.binary = binary
        self.port = free_port()
        self.dir = tmp_path / f"redis-{self.port}"
        self.dir.mkdir()
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> None:
        self.proc = subprocess.Popen(
            [
                self.binary,
                "--bind",
                "127.0.0.1",
                "--port",
                str(self.port),
                "--save",
                "",
                "--appendonly",
                "no",
                "--dir",
                str(self.dir),
            ],
            stdout=(self.dir / "redis.log").open("ab"),
            stderr=subprocess.STDOUT,
        )
        import redis

        client = redis.Redis.from_url(self.url, socket_connect_timeout=0.5)
        deadline = time.monotonic() + 10
        while True:
            try:
                client.ping()
                break
            except redis.RedisError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        client.close()

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(10)
        self.proc = None
