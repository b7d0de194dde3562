"""POST /v1/trips and GET /v1/trips/{id} through real HTTP (uvicorn + httpx)."""

from __future__ import annotations

import gzip
import time
import zlib
from collections.abc import Callable, Iterator

import httpx
import orjson
import pytest
import sqlalchemy as sa
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from .conftest import LiveServer
from .tripdata import trip_bytes, trip_doc

JSON = {"Content-Type": "application/json"}
GZIP = {"Content-Type": "application/json", "Content-Encoding": "gzip"}


def count_rows(url: str, table: str) -> int:
    engine = sa.create_engine(url)
    with engine.connect() as conn:
        n = int(conn.execute(sa.text(f"SELECT count(*) FROM {table}")).scalar_one())
    engine.dispose()
    return n


@pytest.fixture
def device(server: LiveServer) -> Iterator[httpx.Client]:
    _, token = server.new_device()
    with server.client(token) as c:
        yield c


def test_upload_is_stored_before_the_202(server: LiveServer, device: httpx.Client) -> None:
    r = device.post("/v1/trips", content=trip_bytes(trip_doc("a")), headers=JSON)
    assert r.status_code == 202, r.text
    assert r.json() == {"trip_id": "a", "status": "queued", "duplicate": False}
    # The answer came after the commit: a fresh connection sees the raw trip.
    url = server.settings.store.resolved_database_url
    engine = sa.create_engine(url)
    with engine.connect() as conn:
        raw, sha, size = conn.execute(
            sa.text("SELECT raw_gzip, raw_sha256, raw_size_bytes FROM trips WHERE trip_id='a'")
        ).one()
    engine.dispose()
    body = gzip.decompress(raw)
    assert body == trip_bytes(trip_doc("a")) and size == len(body)
    import hashlib

    assert sha == hashlib.sha256(body).hexdigest()
    r = device.get("/v1/trips/a")
    assert r.status_code == 200
    got = r.json()
    assert got["status"] == "queued" and got["reason"] is None and got["attempts"] == 0


def test_gzip_upload_and_identical_reupload(server: LiveServer, device: httpx.Client) -> None:
    doc = trip_doc("g")
    r1 = device.post("/v1/trips", content=trip_bytes(doc, compress=True), headers=GZIP)
    assert r1.status_code == 202
    # the same trip again, this time uncompressed: same content, nothing new stored
    r2 = device.post("/v1/trips", content=trip_bytes(doc), headers=JSON)
    assert r2.status_code == 202
    assert r2.json() == {"trip_id": "g", "status": "queued", "duplicate": True}
    assert count_rows(server.settings.store.resolved_database_url, "trips") == 1


def test_same_trip_id_other_content_is_409(server: LiveServer, device: httpx.Client) -> None:
    assert device.post("/v1/trips", content=trip_bytes(trip_doc("c")), headers=JSON).is_success
    other = trip_bytes(trip_doc("c", seed=1))
    r = device.post("/v1/trips", content=other, headers=JSON)
    assert r.status_code == 409
    assert "different content" in r.json()["detail"]


def test_same_trip_id_from_another_device_is_409(server: LiveServer, device: httpx.Client) -> None:
    body = trip_bytes(trip_doc("shared"))
    assert device.post("/v1/trips", content=body, headers=JSON).status_code == 202
    _, token2 = server.new_device("second")
    with server.client(token2) as other:
        assert other.post("/v1/trips", content=body, headers=JSON).status_code == 409


@pytest.mark.parametrize(
    ("headers", "status"),
    [
        ({"Content-Type": "text/plain"}, 415),
        ({"Content-Type": "application/xml"}, 415),
        ({}, 415),
        ({"Content-Type": "application/json; charset=latin-1"}, 415),
        ({"Content-Type": "application/json", "Content-Encoding": "br"}, 415),
        ({"Content-Type": "application/json; charset=utf-8"}, 202),
        ({"Content-Type": "Application/JSON", "Content-Encoding": "identity"}, 202),
    ],
)
def test_content_type_and_encoding(
    device: httpx.Client, headers: dict[str, str], status: int
) -> None:
    r = device.post("/v1/trips", content=trip_bytes(trip_doc("ct")), headers=headers)
    assert r.status_code == status, r.text


def test_corrupt_gzip_and_bad_json_are_400(device: httpx.Client) -> None:
    good = trip_bytes(trip_doc("z"), compress=True)
    for body in (b"not gzip at all", good[: len(good) // 2], good[:-3] + b"xyz"):
        r = device.post("/v1/trips", content=body, headers=GZIP)
        assert r.status_code == 400, (body[:10], r.text)
        assert "gzip" in r.json()["detail"]
    r = device.post("/v1/trips", content=b'{"schema": ', headers=JSON)
    assert r.status_code == 400 and "JSON" in r.json()["detail"]
    r = device.post("/v1/trips", content=gzip.compress(b"[1, 2"), headers=GZIP)
    assert r.status_code == 400


def test_schema_errors_are_422_naming_the_field(device: httpx.Client) -> None:
    doc = trip_doc("bad")
    del doc["streams"]["gyroscope"]
    r = device.post("/v1/trips", content=trip_bytes(doc), headers=JSON)
    assert r.status_code == 422
    detail = r.json()["detail"][0]
    assert detail["loc"] == ["body", "streams", "gyroscope"] and detail["type"] == "trip_invalid"
    doc = trip_doc("bad2")
    doc["streams"]["gps"]["lat"] = doc["streams"]["gps"]["lat"][:3]
    r = device.post("/v1/trips", content=trip_bytes(doc), headers=JSON)
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["body", "streams", "gps", "lat"]
    r = device.post("/v1/trips", content=b"[]", headers=JSON)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body"]


@pytest.fixture
def small_cap_server(server_factory: Callable[..., LiveServer], sqlite_url: str) -> LiveServer:
    return server_factory(sqlite_url, max_upload_bytes=200_000, max_decompressed_bytes=1_000_000)


def _post_or_closed(client: httpx.Client, **kwargs: object) -> int:
    """Status of the answer; a server that answered 413 may close before the upload ends."""
    try:
        return client.post("/v1/trips", **kwargs).status_code  # type: ignore[arg-type]
    except (httpx.WriteError, httpx.RemoteProtocolError, httpx.ReadError):
        return -1


def test_body_over_the_cap_is_413(small_cap_server: LiveServer) -> None:
    _, token = small_cap_server.new_device()
    big = trip_bytes(trip_doc("big", seconds=60))
    assert len(big) > 200_000
    with small_cap_server.client(token) as c:
        r = c.post("/v1/trips", content=big, headers=JSON)
        assert r.status_code == 413

        def chunks() -> Iterator[bytes]:
            for i in range(0, len(big), 16_384):
                yield big[i : i + 16_384]

        # chunked transfer: no Content-Length, counted while streaming
        status = _post_or_closed(c, content=chunks(), headers=JSON)
        assert status in (413, -1)
        with small_cap_server.client(token) as fresh:
            r = fresh.post("/v1/trips", content=chunks(), headers=JSON)
            assert r.status_code == 413
        assert count_rows(small_cap_server.settings.store.resolved_database_url, "trips") == 0


def test_gzip_bomb_is_413_and_cheap(small_cap_server: LiveServer) -> None:
    _, token = small_cap_server.new_device()
    compressor = zlib.compressobj(9, zlib.DEFLATED, 16 + zlib.MAX_WBITS)
    # 2 GiB of spaces in ~2 MB... trimmed to stay under the 200 kB transfer cap: 190 MiB
    bomb = compressor.compress(b" " * (190 << 20)) + compressor.flush()
    assert len(bomb) < 200_000
    t0 = time.monotonic()
    with small_cap_server.client(token) as c:
        r = c.post("/v1/trips", content=bomb, headers=GZIP)
    assert r.status_code == 413
    assert "decompressed" in r.json()["detail"]
    # stopped at the 1 MB cap, not after inflating 190 MiB
    assert time.monotonic() - t0 < 2.0


def test_get_trip_visibility(server: LiveServer, device: httpx.Client) -> None:
    assert device.post("/v1/trips", content=trip_bytes(trip_doc("mine")), headers=JSON).is_success
    _, other_token = server.new_device("other")
    with server.client(other_token) as other:
        assert other.get("/v1/trips/mine").status_code == 404
        assert other.get("/v1/trips/nope").status_code == 404
    with server.operator as op:
        r = op.get("/v1/trips/mine")
        assert r.status_code == 200 and r.json()["trip_id"] == "mine"
    with server.client() as anonymous:
        assert anonymous.get("/v1/trips/mine").status_code == 401


@settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    body=st.one_of(
        st.binary(max_size=300),
        st.recursive(
            st.none() | st.booleans() | st.floats(allow_nan=False) | st.text(max_size=20),
            lambda inner: (
                st.lists(inner, max_size=4)
                | st.dictionaries(st.text(max_size=10), inner, max_size=4)
            ),
            max_leaves=20,
        ).map(lambda v: orjson.dumps(v)),
        st.builds(
            lambda d: orjson.dumps(
                {"schema": "roadgrade.trip/v1", "trip_id": "h", "device_id": "p", "streams": d}
            ),
            st.dictionaries(
                st.sampled_from(["accelerometer", "gyroscope", "gps", "obd_speed"]),
                st.dictionaries(
                    st.sampled_from(["t", "x", "y", "z", "lat", "lon", "speed"]),
                    st.lists(st.floats() | st.none() | st.text(max_size=3), max_size=5),
                ),
            ),
        ),
    ),
    gz=st.booleans(),
)
def test_no_client_input_gives_a_500(device: httpx.Client, body: bytes, gz: bool) -> None:
    payload = gzip.compress(body) if gz else body
    r = device.post("/v1/trips", content=payload, headers=GZIP if gz else JSON)
    assert r.status_code in (202, 400, 409, 413, 415, 422), r.text
    assert "Traceback" not in r.text
