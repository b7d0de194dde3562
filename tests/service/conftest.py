"""Fixtures of the service tests: real SQLite, PostgreSQL/PostGIS, Redis and HTTP servers.

PostgreSQL: a fresh database per test session on ROADGRADE_TEST_DATABASE_URL's server (default
postgresql+psycopg://postgres@127.0.0.1:5432/test), migrated with `alembic upgrade head` and
dropped at the end. Redis: ROADGRADE_TEST_REDIS_URL (default redis://127.0.0.1:6379/15).
A service that cannot be reached skips its tests locally and FAILS them when CI=true.
"""

from __future__ import annotations

import os
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import orjson
import pytest
import sqlalchemy as sa
import uvicorn
from sqlalchemy.engine import make_url

from app.api.main import create_app
from app.settings import Settings
from app.store import Database, migrate
from app.store.models import Base

from .helpers import (
    CeleryWorker,
    PrivateRedis,
    free_port,
    grade_of,
    import_grid,
    publish_constant_grades,
)

OPERATOR_TOKEN = "op-test-token-0123456789abcdef"
DEFAULT_PG_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/test"
DEFAULT_REDIS_URL = "redis://127.0.0.1:6379/15"


def service_missing(what: str) -> None:
    """Skip locally; fail when CI=true (a CI run must not pass by skipping its servers)."""
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"{what} is required when CI=true", pytrace=False)
    pytest.skip(f"{what} not available")


# --- PostgreSQL -----------------------------------------------------------------------------


@pytest.fixture(scope="session")
def pg_url() -> Iterator[str]:
    base = os.environ.get("ROADGRADE_TEST_DATABASE_URL", DEFAULT_PG_URL)
    admin_engine = sa.create_engine(base, isolation_level="AUTOCOMMIT")
    try:
        with admin_engine.connect() as conn:
            conn.execute(sa.text("SELECT 1"))
            has_postgis = conn.execute(
                sa.text("SELECT count(*) FROM pg_available_extensions WHERE name = 'postgis'")
            ).scalar()
    except sa.exc.OperationalError as exc:
        admin_engine.dispose()
        service_missing(f"PostgreSQL at {base} ({exc.orig})")
    if not has_postgis:
        admin_engine.dispose()
        service_missing("the PostGIS extension (apt-get install postgresql-15-postgis-3)")
    name = f"roadgrade_test_{os.getpid()}_{uuid.uuid4().hex[:6]}"
    with admin_engine.connect() as conn:
        conn.execute(sa.text(f'CREATE DATABASE "{name}"'))
    url = make_url(base).set(database=name).render_as_string(hide_password=False)
    try:
        migrate.upgrade(url)
        yield url
    finally:
        with admin_engine.connect() as conn:
            conn.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin_engine.dispose()


def _truncate_all(url: str) -> None:
    engine = sa.create_engine(url)
    tables = ", ".join(t.name for t in Base.metadata.sorted_tables)
    with engine.begin() as conn:
        conn.execute(sa.text(f"TRUNCATE {tables} RESTART IDENTITY CASCADE"))
    engine.dispose()


@pytest.fixture
def pg_clean_url(pg_url: str) -> str:
    """The session's PostgreSQL database, emptied for this test."""
    _truncate_all(pg_url)
    return pg_url


# --- SQLite ---------------------------------------------------------------------------------


@pytest.fixture
def sqlite_url(tmp_path: Path) -> str:
    url = f"sqlite:///{tmp_path / 'roadgrade.db'}"
    migrate.upgrade(url)
    return url


@pytest.fixture(
    params=["sqlite", pytest.param("postgis", marks=pytest.mark.postgis)],
)
def db_url(request: pytest.FixtureRequest) -> str:
    """A migrated, empty database: SQLite in tmp_path, or the PostGIS test database."""
    if request.param == "sqlite":
        return str(request.getfixturevalue("sqlite_url"))
    return str(request.getfixturevalue("pg_clean_url"))


@pytest.fixture
def db(db_url: str) -> Iterator[Database]:
    database = Database(db_url)
    yield database
    database.dispose()


# --- Redis ----------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def redis_url() -> str:
    import redis

    url = os.environ.get("ROADGRADE_TEST_REDIS_URL", DEFAULT_REDIS_URL)
    client = redis.Redis.from_url(url, socket_connect_timeout=2)
    try:
        client.ping()
    except redis.RedisError as exc:
        service_missing(f"Redis at {url} ({exc})")
    finally:
        client.close()
    return url


@pytest.fixture
def redis_clean_url(redis_url: str) -> str:
    import redis

    client = redis.Redis.from_url(redis_url)
    client.flushdb()
    client.close()
    return redis_url


@pytest.fixture
def private_redis(tmp_path: Path) -> Iterator[PrivateRedis]:
    """A redis-server of the test's own, started; stopped at the end whatever happened."""
    server = PrivateRedis(tmp_path)
    server.start()
    try:
        yield server
    finally:
        server.stop()


# --- Celery workers -------------------------------------------------------------------------


@pytest.fixture
def start_celery_worker(tmp_path: Path) -> Iterator[Callable[..., CeleryWorker]]:
    """`start(db_url, redis_url, world, name, beat=True, **ROADGRADE_overrides)` starts a
    Celery worker process (`CeleryWorker.start`); every one is stopped at the end."""
    started: list[CeleryWorker] = []

    def start(
        db_url: str, redis_url: str, world: World, name: str = "w1", **options: Any
    ) -> CeleryWorker:
        worker = CeleryWorker.start(tmp_path, db_url, redis_url, world, name, **options)
        started.append(worker)
        return worker

    yield start
    for worker in started:
        worker.stop()


# --- HTTP servers ---------------------------------------------------------------------------


@dataclass
class LiveServer:
    url: str
    settings: Settings
    server: uvicorn.Server
    thread: threading.Thread

    def client(self, token: str | None = None, **kwargs: Any) -> httpx.Client:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=60.0, **kwargs)

    @property
    def operator(self) -> httpx.Client:
        return self.client(OPERATOR_TOKEN)

    def new_device(self, label: str = "phone") -> tuple[str, str]:
        with self.operator as c:
            r = c.post("/v1/admin/devices", json={"label": label})
            assert r.status_code == 201, r.text
            body = r.json()
            return body["device_id"], body["token"]

    def import_roads(
        self, roads: dict[str, Any] | bytes, media_type: str = "application/geo+json"
    ) -> dict[str, Any]:
        """A road network imported by the operator (201 asserted); the import's counts."""
        body = roads if isinstance(roads, bytes) else orjson.dumps(roads)
        with self.operator as op:
            r = op.post("/v1/admin/roads", content=body, headers={"Content-Type": media_type})
        assert r.status_code == 201, r.text
        return dict(r.json())

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(30)


def start_server(settings: Settings) -> LiveServer:
    """uvicorn on a free port in a thread, serving create_app(settings)."""
    port = free_port()
    config = uvicorn.Config(
        create_app(settings), host="127.0.0.1", port=port, log_level="warning", lifespan="on"
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name=f"uvicorn-{port}", daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.02)
    return LiveServer(f"http://127.0.0.1:{port}", settings, server, thread)


def make_settings(database_url: str, tmp_path: Path, **overrides: Any) -> Settings:
    """The API's settings for a test server. The read memo is off unless a test turns it on
    (`read_memo_mb=...`): it learns of a write through a notification that arrives a moment
    after the writer's COMMIT returns, so a test that reads the instant after it writes would
    race it; tests/service/test_svc_read_memo.py tests it, waiting as a client would."""
    values: dict[str, Any] = {
        "data_dir": tmp_path,
        "database_url": database_url,
        "operator_tokens": [OPERATOR_TOKEN],
        "worker": "none",
        "redis_url": None,
        "read_memo_mb": 0,
    }
    values.update(overrides)
    return Settings.build(**values)


@pytest.fixture
def server_factory(tmp_path: Path) -> Iterator[Callable[..., LiveServer]]:
    started: list[LiveServer] = []

    def factory(database_url: str, **overrides: Any) -> LiveServer:
        srv = start_server(make_settings(database_url, tmp_path, **overrides))
        started.append(srv)
        return srv

    yield factory
    for srv in started:
        srv.stop()


@pytest.fixture
def server(server_factory: Callable[..., LiveServer], sqlite_url: str) -> LiveServer:
    """The API on the embedded SQLite database, enqueuing nothing (no worker)."""
    return server_factory(sqlite_url)


GridWorld = tuple[LiveServer, dict[str, float | None], str]
"""(server, segment id -> constant grade in degrees or None, the one unpublished segment)."""


@pytest.fixture
def grid_world(server_factory: Callable[..., LiveServer], db_url: str) -> GridWorld:
    """A 4 x 4 street grid (k = 3) with a constant grade per segment (`grade_of`): segment 0
    unpublished (2 devices), segment 1 without any grade."""
    srv = server_factory(db_url, min_devices=3)
    ids = import_grid(srv, 4)
    grades: dict[str, float | None] = {seg_id: grade_of(k) for k, seg_id in enumerate(ids)}
    grades[ids[1]] = None
    publish_constant_grades(db_url, grades, hidden={ids[0]})
    return srv, grades, ids[0]


# --- simulated world ------------------------------------------------------------------------


@dataclass
class World:
    """The simulator's 'small' scenario written to disk (roads, DEM, trips, truth)."""

    root: Path
    roads_bytes: bytes
    dem_path: Path
    trip_paths: list[Path]
    truth: Any
    device_of: dict[str, str]  # trip_id -> the document's device_id

    def trip_payload(self, path: Path) -> bytes:
        return path.read_bytes()  # .json.gz, sent with Content-Encoding: gzip


@pytest.fixture(scope="session")
def small_world(tmp_path_factory: pytest.TempPathFactory) -> World:
    import gzip

    import orjson

    from app.simulation import load_truth, simulate

    root = tmp_path_factory.mktemp("world")
    simulate("small", 7, root)
    trips = sorted((root / "trips").glob("*.json.gz"))
    device_of = {}
    for p in trips:
        doc = orjson.loads(gzip.decompress(p.read_bytes()))
        device_of[doc["trip_id"]] = doc["device_id"]
    return World(
        root=root,
        roads_bytes=(root / "roads.geojson").read_bytes(),
        dem_path=root / "dem.tif",
        trip_paths=trips,
        truth=load_truth(root / "truth.json"),
        device_of=device_of,
    )
