"""Sensor Logger HTTP Push (`POST /v1/ingest/sensorlogger`) through real HTTP: batches stored as
they arrive (out of order, retried), sessions finalised into trips by the in-process worker's
periodic finaliser, 499 notices, tokens. Batches are made from the real iOS recording in
../shared/data and from a simulated drive (which the pipeline turns into passes)."""

from __future__ import annotations

import csv
import gzip
import io
import random
import statistics
import time
import zipfile
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import httpx
import numpy as np
import orjson
import pytest
import sqlalchemy as sa
from pushdata import push_batches
from shared_data import require_shared

from app.importers import assemble_sensorlogger_push
from app.processing.decode import PUSH_MEDIA_TYPE, decode_trip
from app.processing.push import push_trip_id
from app.trips.parse import TripLimits

from .conftest import LiveServer, World
from .helpers import CeleryWorker, stored_trip

pytestmark = pytest.mark.timeout(180)

PUSH = "/v1/ingest/sensorlogger"
IOS_ZIP = "sensorlogger-ios-waterways/SensorLogger-2025-04-28_22-04-35.zip"
DEVICE_NAME = "sl-device-7"  # the deviceId of the pushed messages


def read_zip_csv(data: bytes, name: str) -> list[dict[str, str]]:
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        member = next(n for n in z.namelist() if n.endswith("/" + name) or n == name)
        return list(csv.DictReader(io.StringIO(z.read(member).decode("utf-8"))))


def messages_from_export(
    data: bytes, sensors: tuple[str, ...], session_id: str = "s-1", batch_s: float = 1.0
) -> list[dict[str, Any]]:
    """HTTP Push bodies of a Sensor Logger zip export: one message per batch period, numbers
    as JSON numbers, no seconds_elapsed, times as integer ns (awesome-sensor-logger PUSHING)."""
    samples: list[tuple[int, dict[str, Any]]] = []
    for sensor in sensors:
        for row in read_zip_csv(data, f"{sensor}.csv"):
            if float(row["seconds_elapsed"]) < 0:
                continue  # pushed samples are those measured during the session
            values = {k: float(v) for k, v in row.items() if k not in ("time", "seconds_elapsed")}
            t = int(row["time"])
            samples.append((t, {"name": sensor.lower(), "time": t, "values": values}))
    return push_batches(samples, session_id, DEVICE_NAME, batch_s)


@pytest.fixture(scope="module")
def ios_export() -> bytes:
    return require_shared(IOS_ZIP).read_bytes()


@pytest.fixture(scope="module")
def ios_messages(ios_export: bytes) -> list[dict[str, Any]]:
    return messages_from_export(
        ios_export,
        ("Accelerometer", "Gravity", "Gyroscope", "Magnetometer", "Location", "Barometer"),
    )


def push(
    c: httpx.Client, msg: dict[str, Any], headers: dict[str, str] | None = None, **kwargs: Any
) -> httpx.Response:
    sent = {"Content-Type": "application/json", **(headers or {})}
    return c.post(PUSH, content=orjson.dumps(msg), headers=sent, **kwargs)


def wait_trip(c: httpx.Client, trip_id: str, statuses: tuple[str, ...], timeout_s: float = 60):
    deadline = time.monotonic() + timeout_s
    while True:
        r = c.get(f"/v1/trips/{trip_id}")
        if r.status_code == 200 and r.json()["status"] in statuses:
            return r.json()
        assert time.monotonic() < deadline, r.text
        time.sleep(0.2)


def push_sessions(srv: LiveServer) -> list[dict[str, Any]]:
    with srv.operator as op:
        r = op.get("/v1/admin/push-sessions")
        assert r.status_code == 200, r.text
        return list(r.json()["sessions"])


def count(url: str, sql: str) -> int:
    engine = sa.create_engine(url)
    with engine.connect() as conn:
        n = int(conn.execute(sa.text(sql)).scalar_one())
    engine.dispose()
    return n


def test_a_real_recording_pushed_out_of_order_and_retried_becomes_one_trip(
    server_factory: Callable[..., LiveServer], db_url: str, ios_messages: list[dict[str, Any]]
) -> None:
    srv = server_factory(db_url, worker="inprocess", push_idle_s=1.5, sweep_interval_s=0.3)
    device_id, token = srv.new_device()
    rng = random.Random(3)
    messy = ios_messages + rng.sample(ios_messages, 20)  # retried deliveries
    rng.shuffle(messy)
    trip_id = push_trip_id(device_id, "s-1", 0)
    answers = []
    with srv.client(token) as c:
        for i, msg in enumerate(messy):
            t0 = time.monotonic()
            r = push(c, msg)
            answers.append(time.monotonic() - t0)
            assert r.status_code == 200, r.text
            assert r.json()["trip_id"] == trip_id
            if i == 5:
                # durable on answering: a fresh connection sees the batches
                n = count(db_url, "SELECT count(*) FROM push_messages")
                assert n == len({m["messageId"] for m in messy[:6]})
        assert sum(push(c, m).json()["status"] == "duplicate" for m in ios_messages[:5]) == 5
        assert statistics.median(answers) < 0.5  # stored, not processed, while the phone waits
        trip = wait_trip(c, trip_id, ("processed", "rejected"))
    # the stationary recording is refused by the method, not by the assembly
    assert trip["status"] == "rejected" and "forward axis" in trip["reason"]
    (part,) = push_sessions(srv)
    assert part["status"] == "closed" and part["trip_id"] == trip_id
    assert part["n_messages"] == len(ios_messages) and part["close_reason"] is None
    assert {"accelerometer", "gravity", "gyroscope", "location", "barometer"} <= set(
        part["sensors"]
    )
    # the stored raw trip is the batches themselves; decoding it gives the ordered assembly
    raw, media, owner = stored_trip(db_url, trip_id)
    kept = count(db_url, "SELECT count(*) FROM push_messages WHERE body_gzip IS NOT NULL")
    assert media == PUSH_MEDIA_TYPE and owner == device_id
    assert kept == 0  # the trip holds the batches now
    decoded = decode_trip(gzip.decompress(raw), media, TripLimits())
    expected = assemble_sensorlogger_push(ios_messages, trip_id=trip_id, device_id=device_id)
    assert decoded.trip_id == trip_id and decoded.device_id == device_id
    np.testing.assert_allclose(
        decoded.gyroscope.t_s, expected.trip["streams"]["gyroscope"]["t"], rtol=0, atol=1e-9
    )
    # the pushed barometer records {pressure, relativeAltitude} became the barometer stream
    assert decoded.barometer is not None and len(decoded.barometer) == 84
    np.testing.assert_array_equal(
        decoded.barometer.pressure_hpa, expected.trip["streams"]["barometer"]["pressure"]
    )
    # a retry of a batch after the session became a trip is still a duplicate
    with srv.client(token) as c:
        assert push(c, ios_messages[7]).json() == {"status": "duplicate", "trip_id": trip_id}
    assert len(push_sessions(srv)) == 1


def test_concurrent_batches_of_a_new_session_make_one_part(
    server_factory: Callable[..., LiveServer], db_url: str, ios_messages: list[dict[str, Any]]
) -> None:
    srv = server_factory(db_url, push_idle_s=600)
    _, token = srv.new_device()
    msgs = ios_messages[:24] * 2  # each batch twice, all at once
    with srv.client(token) as c, ThreadPoolExecutor(8) as pool:
        codes = list(pool.map(lambda m: push(c, m).status_code, msgs))
    assert codes == [200] * len(msgs)
    (part,) = push_sessions(srv)
    assert part["part"] == 0 and part["status"] == "open" and part["n_messages"] == 24
    assert count(db_url, "SELECT count(*) FROM push_messages") == 24


def test_a_new_session_ends_the_previous_one_at_once(
    server_factory: Callable[..., LiveServer], sqlite_url: str, ios_messages: list[dict[str, Any]]
) -> None:
    # no idle timeout within the test: only the new sessionId can end the first recording
    srv = server_factory(sqlite_url, worker="inprocess", push_idle_s=3600)
    device_id, token = srv.new_device()
    with srv.client(token) as c:
        for msg in ios_messages[:10]:
            assert push(c, msg).status_code == 200
        first = push_trip_id(device_id, "s-1", 0)
        second = {**ios_messages[10], "sessionId": "s-2", "messageId": 0}
        assert push(c, second).json()["trip_id"] == push_trip_id(device_id, "s-2", 0)
        trip = wait_trip(c, first, ("processed", "rejected"), timeout_s=30)
        # ten seconds are too short for a trip: rejected with the validator's reason
        assert trip["status"] == "rejected" and "fixes; at least 10" in trip["reason"]
        assert c.get(f"/v1/trips/{push_trip_id(device_id, 's-2', 0)}").status_code == 404
    parts = {p["session_id"]: p for p in push_sessions(srv)}
    assert parts["s-1"]["status"] == "closed" and parts["s-1"]["close_reason"] == "new_session"
    assert parts["s-2"]["status"] == "open"


def test_a_batch_after_the_session_became_a_trip_opens_the_next_part(
    server_factory: Callable[..., LiveServer], sqlite_url: str, ios_messages: list[dict[str, Any]]
) -> None:
    srv = server_factory(sqlite_url, worker="inprocess", push_idle_s=0.5, sweep_interval_s=0.2)
    device_id, token = srv.new_device()
    with srv.client(token) as c:
        for msg in ios_messages[:5]:
            push(c, msg)
        wait_trip(c, push_trip_id(device_id, "s-1", 0), ("processed", "rejected"))
        late = push(c, ios_messages[50])
        assert late.json()["trip_id"] == push_trip_id(device_id, "s-1", 1)
        wait_trip(c, push_trip_id(device_id, "s-1", 1), ("processed", "rejected"))
    parts = sorted(push_sessions(srv), key=lambda p: p["part"])
    assert [p["part"] for p in parts] == [0, 1]
    assert [p["n_messages"] for p in parts] == [5, 1]


def test_a_session_without_gyroscope_gets_one_499_and_ends_rejected(
    server_factory: Callable[..., LiveServer], sqlite_url: str, ios_export: bytes
) -> None:
    srv = server_factory(sqlite_url, worker="inprocess", push_idle_s=1.0, sweep_interval_s=0.2)
    device_id, token = srv.new_device()
    msgs = messages_from_export(ios_export, ("Accelerometer", "Location"))
    with srv.client(token) as c:
        answers = [push(c, m) for m in msgs[:6]]
        codes = [r.status_code for r in answers]
        # shown once per recording, after a few batches prove the sensors are off
        assert codes == [200, 200, 499, 200, 200, 200], codes
        notice = answers[2]
        assert notice.headers["content-type"].startswith("text/plain")
        assert notice.text == (
            "roadgrade: enable the Gyroscope and Gravity sensors; "
            "this recording cannot be used without them"
        )
        trip = wait_trip(c, push_trip_id(device_id, "s-1", 0), ("rejected", "processed"))
    assert trip["status"] == "rejected"
    assert "no gyroscope samples were pushed" in trip["reason"]
    (part,) = push_sessions(srv)
    assert part["notice"] == notice.text


def test_tokens_in_the_header_or_the_url_and_the_notices_for_bad_ones(
    server: LiveServer, ios_messages: list[dict[str, Any]]
) -> None:
    device_id, token = server.new_device()
    msg = ios_messages[0]
    with server.client() as c:
        r = push(c, msg)
        assert r.status_code == 499 and "no device token" in r.text
        r = push(c, msg, params={"token": token})
        assert r.status_code == 200 and r.json()["status"] == "stored"
        r = push(c, {**msg, "messageId": 1}, headers={"Authorization": f"Bearer {token}"})
        assert r.status_code == 200
        r = push(c, msg, params={"token": "not-a-token"})
        assert r.status_code == 499 and "unknown or revoked" in r.text
        r = push(c, msg, headers={"Authorization": "Bearer op-test-token-0123456789abcdef"})
        assert r.status_code == 499 and "operator token" in r.text
    with server.operator as op:
        assert op.delete(f"/v1/admin/devices/{device_id}").status_code == 204
    with server.client(token) as c:
        r = push(c, {**msg, "messageId": 2})
        assert r.status_code == 499 and "unknown or revoked" in r.text


def test_batches_beyond_the_device_request_limit_are_told_to_slow_down(
    server_factory: Callable[..., LiveServer], sqlite_url: str, ios_messages: list[dict[str, Any]]
) -> None:
    srv = server_factory(sqlite_url, rate_limit_requests_per_min=6, rate_limit_request_burst=3)
    _, token = srv.new_device()
    with srv.client(token) as c:
        answers = [push(c, m) for m in ios_messages[:4]]
    assert [r.status_code for r in answers] == [200, 200, 200, 499]
    assert answers[3].text == "roadgrade: too many batches per minute; set a longer push interval"
    assert [p["n_messages"] for p in push_sessions(srv)] == [3]


@pytest.mark.parametrize(
    ("body", "status", "text"),
    [
        (b"not json", 400, "not valid JSON"),
        (b"[]", 400, "JSON object"),
        (b'{"messageId": "1", "sessionId": "s", "payload": []}', 400, "messageId"),
        (b'{"messageId": 1, "sessionId": "", "payload": []}', 400, "sessionId"),
        (b'{"messageId": 1, "sessionId": "s", "payload": {}}', 400, "payload"),
        (b'{"messageId": 1, "sessionId": "s", "payload": [{"time": 1}]}', 400, "name"),
    ],
)
def test_malformed_batches_are_400(server: LiveServer, body: bytes, status: int, text: str) -> None:
    _, token = server.new_device()
    with server.client(token) as c:
        r = c.post(PUSH, content=body, headers={"Content-Type": "application/json"})
        assert r.status_code == status and text in r.text, r.text


def test_gzip_batches_and_the_batch_size_cap(
    server_factory: Callable[..., LiveServer], sqlite_url: str, ios_messages: list[dict[str, Any]]
) -> None:
    srv = server_factory(sqlite_url, push_max_batch_bytes=20_000)
    _, token = srv.new_device()
    small = {**ios_messages[0], "payload": ios_messages[0]["payload"][:20]}
    with srv.client(token) as c:
        r = c.post(
            PUSH,
            content=gzip.compress(orjson.dumps(small)),
            headers={"Content-Type": "application/json", "Content-Encoding": "gzip"},
        )
        assert r.status_code == 200, r.text
        big = orjson.dumps(ios_messages[1])
        assert len(big) > 20_000
        r = c.post(PUSH, content=big, headers={"Content-Type": "application/json"})
        assert r.status_code == 499 and "shorter push interval" in r.text
        # a gzip bomb is stopped at the cap too
        r = c.post(
            PUSH,
            content=gzip.compress(b" " * 10_000_000),
            headers={"Content-Type": "application/json", "Content-Encoding": "gzip"},
        )
        assert r.status_code == 499


def drive_messages(doc: dict[str, Any], batch_s: float = 10.0) -> list[dict[str, Any]]:
    """A simulated trip as Sensor Logger (Android) would push it: totalacceleration (with
    gravity), gyroscope and location."""
    streams = doc["streams"]
    samples: list[tuple[int, dict[str, Any]]] = []
    for name, stream in (("totalacceleration", "accelerometer"), ("gyroscope", "gyroscope")):
        s = streams[stream]
        for t, x, y, z in zip(s["t"], s["x"], s["y"], s["z"], strict=True):
            ns = round(t * 1e9)
            samples.append((ns, {"name": name, "time": ns, "values": {"x": x, "y": y, "z": z}}))
    g = streams["gps"]
    for i, t in enumerate(g["t"]):
        ns = round(t * 1e9)
        values = {
            "latitude": g["lat"][i],
            "longitude": g["lon"][i],
            "speed": g["speed"][i],
            "bearing": g["bearing"][i],
            "horizontalAccuracy": g["accuracy"][i],
            "altitude": g["altitude"][i],
        }
        samples.append((ns, {"name": "location", "time": ns, "values": values}))
    return push_batches(samples, "drive-1", DEVICE_NAME, batch_s)


@pytest.mark.slow
def test_a_drive_pushed_live_is_processed_into_passes(
    server_factory: Callable[..., LiveServer], sqlite_url: str, small_world: World
) -> None:
    srv = server_factory(
        sqlite_url,
        worker="inprocess",
        dem=small_world.dem_path,
        push_idle_s=1.0,
        sweep_interval_s=0.3,
        min_devices=1,
    )
    srv.import_roads(small_world.roads_bytes)
    device_id, token = srv.new_device()
    doc = orjson.loads(gzip.decompress(small_world.trip_paths[0].read_bytes()))
    msgs = drive_messages(doc)
    random.Random(1).shuffle(msgs)
    with srv.client(token) as c:
        for m in msgs:
            assert push(c, m).status_code == 200
        trip = wait_trip(c, push_trip_id(device_id, "drive-1", 0), ("processed", "rejected"), 120)
    assert trip["status"] == "processed", trip["reason"]
    assert trip["summary"]["passes"] > 0 and trip["summary"]["segments_covered"] > 0


@pytest.mark.redis
@pytest.mark.celery
@pytest.mark.postgis
@pytest.mark.slow
def test_celery_beat_finalises_an_idle_session(
    server_factory: Callable[..., LiveServer],
    pg_clean_url: str,
    redis_clean_url: str,
    small_world: World,
    start_celery_worker: Callable[..., CeleryWorker],
    ios_messages: list[dict[str, Any]],
) -> None:
    # The API only stores the batches; the finaliser runs on beat's schedule in the worker.
    srv = server_factory(
        pg_clean_url,
        worker="celery",
        redis_url=redis_clean_url,
        push_idle_s=1.0,
    )
    worker = start_celery_worker(pg_clean_url, redis_clean_url, small_world, "push")
    device_id, token = srv.new_device()
    with srv.client(token) as c:
        for msg in ios_messages:
            assert push(c, msg).status_code == 200
        trip = wait_trip(c, push_trip_id(device_id, "s-1", 0), ("processed", "rejected"), 90)
    assert trip["status"] == "rejected" and "forward axis" in trip["reason"]
    assert "roadgrade.finalise_push_sessions" in worker.log()
