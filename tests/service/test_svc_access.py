"""Who may do what: token storage and comparison, revocation, device/operator separation, and the
per-device rate limits (in-process, shared through Redis, and with Redis down)."""

from __future__ import annotations

import hashlib
import logging
import re
import time
from collections.abc import Callable, Iterator
from typing import Any

import httpx
import pytest
import redis
import sqlalchemy as sa
from fastapi.routing import APIRoute

from app.api.deps import _is_operator
from app.api.main import create_app
from app.api.ratelimit import REDIS_RETRY_S, Limit, LocalBuckets
from app.settings import Settings

from .conftest import OPERATOR_TOKEN, LiveServer
from .helpers import PrivateRedis, app_routes
from .tripdata import trip_bytes, trip_doc

JSON = {"Content-Type": "application/json"}


# --- tokens ----------------------------------------------------------------------------------


def every_stored_value(url: str) -> Iterator[tuple[str, str, Any]]:
    """(table, column, value) of every text or binary value in the database."""
    engine = sa.create_engine(url)
    try:
        inspector = sa.inspect(engine)
        with engine.connect() as conn:
            for table in set(inspector.get_table_names()) - {"spatial_ref_sys"}:
                for col in inspector.get_columns(table):
                    if isinstance(col["type"], sa.String | sa.Text | sa.LargeBinary | sa.JSON):
                        q = sa.text(f'SELECT "{col["name"]}" FROM "{table}"')
                        for (value,) in conn.execute(q):
                            yield table, col["name"], value
    finally:
        engine.dispose()


@pytest.mark.parametrize("db_kind", ["sqlite", pytest.param("postgis", marks=pytest.mark.postgis)])
def test_tokens_are_stored_as_sha256_only(
    server_factory: Callable[..., LiveServer],
    request: pytest.FixtureRequest,
    db_kind: str,
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.DEBUG)
    url = request.getfixturevalue("sqlite_url" if db_kind == "sqlite" else "pg_clean_url")
    srv = server_factory(url)
    issued = [srv.new_device(f"phone-{i}") for i in range(3)]
    with srv.client(issued[0][1]) as dev:
        assert dev.post("/v1/trips", content=trip_bytes(trip_doc("t")), headers=JSON).is_success
    hashes = {v for t, c, v in every_stored_value(url) if (t, c) == ("devices", "token_hash")}
    assert hashes == {hashlib.sha256(tok.encode()).hexdigest() for _, tok in issued}
    for table, column, value in every_stored_value(url):
        text = value if isinstance(value, str) else str(value)
        for _, token in issued:
            assert token not in text, (table, column)
    for _, token in issued:
        assert token not in caplog.text
    # the listing shows no token either
    with srv.operator as op:
        assert all(tok not in op.get("/v1/admin/devices").text for _, tok in issued)


def _fastest(call: Callable[[], object], repeat: int = 25) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - t0)
    return best


def test_operator_tokens_are_compared_in_constant_time() -> None:
    """A guess that differs from a 1 MiB operator token in its first byte takes as long to
    refuse as one that differs in its last byte (a short-circuit comparison would answer the
    first ~100x faster: the control below shows the measurement can tell)."""
    n = 1 << 20
    token = "a" * n
    first_wrong = "b" + "a" * (n - 1)
    last_wrong = "a" * (n - 1) + "b"
    assert not _is_operator(first_wrong, [token]) and not _is_operator(last_wrong, [token])
    assert _is_operator(token, ["other", token])
    early = _fastest(lambda: _is_operator(first_wrong, [token]))
    late = _fastest(lambda: _is_operator(last_wrong, [token]))
    assert 0.5 < late / early < 2.0, (early, late)
    eq_early = _fastest(lambda: first_wrong == token)
    eq_late = _fastest(lambda: last_wrong == token)
    assert eq_late / eq_early > 5.0, (eq_early, eq_late)
    # every configured token is compared, wherever the match is
    many = [f"tok-{i:04d}-" + "x" * 4096 for i in range(200)]
    t_first = _fastest(lambda: _is_operator(many[0], many))
    t_none = _fastest(lambda: _is_operator("nope", many))
    assert 0.3 < t_first / t_none < 3.0, (t_first, t_none)


@pytest.mark.postgis
def test_revocation_applies_at_once_on_every_api_instance(
    server_factory: Callable[..., LiveServer], pg_clean_url: str
) -> None:
    a = server_factory(pg_clean_url)
    b = server_factory(pg_clean_url)
    device_id, token = a.new_device()
    with b.client(token) as dev:
        assert dev.get("/v1/trips/none").status_code == 404  # known token, no such trip
        with a.operator as op:
            assert op.delete(f"/v1/admin/devices/{device_id}").status_code == 204
        r = dev.get("/v1/trips/none")
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
        r = dev.post("/v1/trips", content=trip_bytes(trip_doc("late")), headers=JSON)
        assert r.status_code == 401


# --- device and operator separation ----------------------------------------------------------


def admin_operations() -> list[tuple[str, str]]:
    app = create_app(Settings.build(operator_tokens=[OPERATOR_TOKEN], worker="none"))
    ops = []
    for r in app_routes(app.routes):
        if isinstance(r, APIRoute) and r.path.startswith("/v1/admin/"):
            path = re.sub(r"\{[^}]+\}", "x", r.path)
            ops += [(m, path) for m in sorted(r.methods) if m != "HEAD"]
    return ops


def test_device_tokens_get_403_on_every_operator_endpoint(server: LiveServer) -> None:
    ops = admin_operations()
    assert len(ops) >= 9  # devices, roads, aggregations, reprocess, stats, ...
    _, token = server.new_device()
    with server.client(token) as dev, server.client() as anon:
        for method, path in ops:
            r = dev.request(method, path, content=b"{}", headers=JSON)
            assert r.status_code == 403, (method, path, r.status_code)
            r = anon.request(method, path, content=b"{}", headers=JSON)
            assert r.status_code == 401, (method, path, r.status_code)


def test_devices_cannot_see_or_touch_other_devices_trips(server: LiveServer) -> None:
    _, alice = server.new_device("alice")
    _, bob = server.new_device("bob")
    with server.client(alice) as a:
        assert a.post("/v1/trips", content=trip_bytes(trip_doc("alices")), headers=JSON).is_success
    with server.client(bob) as b:
        # indistinguishable from a trip that does not exist
        for method in ("GET", "DELETE"):
            mine = b.request(method, "/v1/trips/alices")
            missing = b.request(method, "/v1/trips/nobodys")
            assert mine.status_code == missing.status_code == 404
            assert mine.json()["detail"].replace("alices", "") == missing.json()["detail"].replace(
                "nobodys", ""
            )
    with server.client(alice) as a:
        assert a.get("/v1/trips/alices").json()["trip_id"] == "alices"


# --- rate limits -----------------------------------------------------------------------------


def test_token_bucket_known_answers() -> None:
    buckets = LocalBuckets()
    limit = Limit("uploads", rate_per_s=0.5, burst=3)
    assert [buckets.take(limit, "d", now=100.0).allowed for _ in range(3)] == [True] * 3
    refused = buckets.take(limit, "d", now=100.0)
    assert not refused.allowed and refused.retry_after_s == pytest.approx(2.0)
    assert buckets.take(limit, "d", now=101.0).retry_after_s == pytest.approx(1.0)
    assert buckets.take(limit, "d", now=102.0).allowed
    assert buckets.take(limit, "other", now=102.0).allowed  # per key
    # idle for burst / rate seconds: full again, and no fuller
    assert [buckets.take(limit, "d", now=200.0).allowed for _ in range(4)] == [True] * 3 + [False]


def post_upload(client: httpx.Client, trip_id: str = "rl") -> httpx.Response:
    # a body refused with 422 still costs a token: the limit is checked before the body is read
    return client.post("/v1/trips", content=b'{"schema": "roadgrade.trip/v1"}', headers=JSON)


def test_uploads_over_the_device_limit_get_429_with_retry_after(
    server_factory: Callable[..., LiveServer], sqlite_url: str
) -> None:
    srv = server_factory(sqlite_url, rate_limit_uploads_per_min=60, rate_limit_upload_burst=3)
    _, token = srv.new_device("busy")
    _, other = srv.new_device("quiet")
    with srv.client(token) as dev:
        assert [post_upload(dev).status_code for _ in range(3)] == [422] * 3
        r = post_upload(dev)
        assert r.status_code == 429 and r.headers["retry-after"] == "1", r.text
        assert "rate limit" in r.json()["detail"]
        # other requests of the device have their own, larger bucket
        assert dev.get("/v1/trips/none").status_code == 404
        with srv.client(other) as quiet:
            assert post_upload(quiet).status_code == 422  # the limit is per device
        time.sleep(1.1)  # Retry-After said 1 s
        assert post_upload(dev).status_code == 422
    with srv.operator as op:  # operators are not limited
        assert all(op.get("/v1/admin/stats").status_code == 200 for _ in range(20))


def test_device_request_limit_and_public_reads(
    server_factory: Callable[..., LiveServer], sqlite_url: str
) -> None:
    srv = server_factory(sqlite_url, rate_limit_requests_per_min=6, rate_limit_request_burst=5)
    _, token = srv.new_device()
    with srv.client(token) as dev:
        codes = [dev.get("/v1/trips/none").status_code for _ in range(6)]
        assert codes == [404] * 5 + [429]
        assert int(dev.get("/v1/trips/none").headers["retry-after"]) >= 9
    # public reads are not limited by default ...
    with srv.client() as anon:
        assert all(
            anon.get("/v1/segments", params={"bbox": "7,43,7.1,43.1"}).status_code == 200
            for _ in range(50)
        )
    # ... and per client address when configured
    limited = server_factory(sqlite_url, rate_limit_public_per_min=60, rate_limit_public_burst=10)
    with limited.client() as anon:
        codes = [
            anon.get("/v1/segments", params={"bbox": "7,43,7.1,43.1"}).status_code
            for _ in range(11)
        ]
        assert codes == [200] * 10 + [429]


@pytest.mark.redis
def test_the_limit_is_shared_by_api_instances_through_redis(
    server_factory: Callable[..., LiveServer], sqlite_url: str, redis_clean_url: str
) -> None:
    limits = {"rate_limit_uploads_per_min": 1, "rate_limit_upload_burst": 4}
    a = server_factory(sqlite_url, redis_url=redis_clean_url, **limits)
    b = server_factory(sqlite_url, redis_url=redis_clean_url, **limits)
    device_id, token = a.new_device()
    with a.client(token) as on_a, b.client(token) as on_b:
        assert [post_upload(on_a).status_code for _ in range(2)] == [422, 422]
        assert [post_upload(on_b).status_code for _ in range(2)] == [422, 422]
        r = post_upload(on_a)
        assert r.status_code == 429 and 55 <= int(r.headers["retry-after"]) <= 60
        assert post_upload(on_b).status_code == 429
    client = redis.Redis.from_url(redis_clean_url)
    try:
        key = f"roadgrade:ratelimit:uploads:{device_id}"
        assert client.exists(key) and 0 < client.pttl(key) <= 4 * 60_000 + 1000
    finally:
        client.close()


@pytest.mark.redis
def test_with_redis_down_each_instance_limits_on_its_own_and_logs_it(
    server_factory: Callable[..., LiveServer],
    sqlite_url: str,
    private_redis: PrivateRedis,
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Defined behaviour: fail open to a local bucket. Requests are served (never a 5xx), each
    API process keeps limiting with its own in-process bucket, one warning per outage is logged,
    and the shared buckets are used again once Redis answers."""
    private = private_redis
    limits = {"rate_limit_uploads_per_min": 1, "rate_limit_upload_burst": 3}
    srv = server_factory(sqlite_url, redis_url=private.url, **limits)
    device_id, token = srv.new_device()
    with srv.client(token) as dev:
        assert post_upload(dev).status_code == 422  # one token taken in Redis
        private.stop()
        t0 = time.monotonic()
        codes = [post_upload(dev).status_code for _ in range(4)]
        assert time.monotonic() - t0 < 3.0  # no waiting on the dead store
        # the local bucket starts full: 3 more, then 429, whatever Redis had counted
        assert codes == [422, 422, 422, 429]
        warnings = [r for r in caplog.records if "Redis unreachable" in r.getMessage()]
        assert len(warnings) == 1 and warnings[0].levelno == logging.WARNING
        private.start()  # empty (no persistence): the shared bucket starts full
        time.sleep(REDIS_RETRY_S + 0.2)
        # back on Redis: the local bucket is empty (it would answer 429), Redis's is full
        assert [post_upload(dev).status_code for _ in range(4)] == [422, 422, 422, 429]
    assert "Redis reachable again" in caplog.text
    client = redis.Redis.from_url(private.url)
    try:
        assert client.exists(f"roadgrade:ratelimit:uploads:{device_id}")
    finally:
        client.close()


def test_rate_limited_operations_document_429() -> None:
    from app.api.routers import segments, trips

    spec = create_app(Settings.build(worker="none")).openapi()
    limited = [
        (m.lower(), r.path)
        for router in (trips.router, segments.router)
        for r in router.routes
        if isinstance(r, APIRoute)
        for m in r.methods
    ]
    assert len(limited) >= 6
    for method, path in limited:
        assert "429" in spec["paths"][path][method]["responses"], (method, path)
