"""Hostile and broken input through real HTTP.

1. Schemathesis over the OpenAPI schema with *all* its default checks (not only "no 5xx"):
   every response must match the documented schema and status codes, for requests sent
   anonymously, with a device token and with an operator token.
2. A table of hostile uploads, each answered with its documented 4xx (or accepted and then
   rejected by the processing with a reason) within a bounded time and a bounded amount of
   memory, measured with tracemalloc around the request in this process (the server runs in a
   thread here).
"""

from __future__ import annotations

import gzip
import io
import time
import tracemalloc
import zipfile
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import orjson
import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import negative_data_rejection, positive_data_acceptance

from app.api.main import create_app
from app.settings import Settings
from app.store import migrate

from .conftest import OPERATOR_TOKEN, LiveServer, make_settings, start_server
from .helpers import GZIP, grid_roads
from .tripdata import trip_doc

JSON = {"Content-Type": "application/json"}


def sqlite_server(
    tmp_path_factory: pytest.TempPathFactory, name: str, **overrides: Any
) -> LiveServer:
    """A live server on a fresh, migrated SQLite database `name`.db in a temporary folder of
    its own, with `overrides` of the test settings."""
    tmp: Path = tmp_path_factory.mktemp(name)
    url = f"sqlite:///{tmp / f'{name}.db'}"
    migrate.upgrade(url)
    return start_server(make_settings(url, tmp, **overrides))


# --- 1. schemathesis with every check --------------------------------------------------------

schema = schemathesis.openapi.from_dict(
    create_app(Settings.build(operator_tokens=[OPERATOR_TOKEN], worker="none")).openapi()
)


@pytest.fixture(scope="module")
def checked_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[LiveServer, str]]:
    # the rate limits are tested on their own (test_svc_access); here they would only turn
    # the generated requests into 429s
    srv = sqlite_server(
        tmp_path_factory,
        "hostile",
        max_bbox_deg2=0.5,
        rate_limit_uploads_per_min=0,
        rate_limit_requests_per_min=0,
    )
    srv.import_roads(grid_roads(3))
    _, token = srv.new_device("fuzzer")
    yield srv, token
    srv.stop()


# "A schema-valid request must be accepted" (positive_data_acceptance) cannot hold where the
# input's validity is more than JSON Schema can say; everything else is checked everywhere.
SEMANTIC_VALIDATION = {
    # equal array lengths, >= 200 samples over >= 30 s, one clock for all streams
    ("POST", "/v1/trips"),
    # bbox is "minlon,minlat,maxlon,maxlat" with ordered values and a capped area
    ("GET", "/v1/segments"),
    ("GET", "/v1/segments.geojson"),
    ("GET", "/v1/segments.csv"),
    ("GET", "/ogc/collections/{collection_id}/items"),
    # x and y must be below 2**z
    ("GET", "/v1/tiles/{z}/{x}/{y}.mvt"),
    # the body must be a road network; the segment ids must exist
    ("POST", "/v1/admin/roads"),
    ("POST", "/v1/admin/aggregations"),
}


@schema.parametrize()
@settings(max_examples=15, deadline=None, suppress_health_check=list(HealthCheck))
def test_every_response_conforms_to_the_schema(
    case: schemathesis.Case, checked_server: tuple[LiveServer, str]
) -> None:
    srv, device_token = checked_server
    excluded = []
    if (case.method.upper(), case.path) in SEMANTIC_VALIDATION:
        excluded.append(positive_data_acceptance)
    if case.path == "/v1/ingest/sensorlogger":
        # Sensor Logger's push protocol refuses with 499 and a text the app shows its user
        # (a missing token included, which the schema does not declare), a status neither
        # data check knows; the status and schema conformance checks still apply
        excluded += [negative_data_rejection, positive_data_acceptance]
    for token in (None, device_token, OPERATOR_TOKEN):
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        case.call_and_validate(
            base_url=srv.url, headers=headers, timeout=60, excluded_checks=excluded
        )


# --- 2. hostile uploads, within bounded memory and time --------------------------------------

MAX_UPLOAD = 4 << 20
MAX_DECOMPRESSED = 16 << 20
MIB = 1 << 20


@pytest.fixture(scope="module")
def capped(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[LiveServer, str]]:
    srv = sqlite_server(
        tmp_path_factory,
        "capped",
        max_upload_bytes=MAX_UPLOAD,
        max_decompressed_bytes=MAX_DECOMPRESSED,
        rate_limit_uploads_per_min=0,
    )
    _, token = srv.new_device("hostile")
    yield srv, token
    srv.stop()


def doc_bytes(edit: Callable[[dict[str, Any]], None], seconds: float = 40.0) -> bytes:
    doc = trip_doc("hostile", seconds=seconds)
    for stream in doc["streams"].values():
        for k, v in stream.items():
            stream[k] = v.tolist()
    edit(doc)
    return orjson.dumps(doc)


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(doc: dict[str, Any]) -> None:
        *head, last = path.split(".")
        node = doc
        for k in head:
            node = node[k]
        node[last] = value(node[last]) if callable(value) else value

    return edit


def _two_clocks(doc: dict[str, Any]) -> None:
    # the IMU in seconds since boot, the GNSS in UNIX seconds
    for name in ("accelerometer", "gyroscope"):
        t = doc["streams"][name]["t"]
        doc["streams"][name]["t"] = [v - t[0] + 5_000.0 for v in t]


def gzip_bomb(n_bytes: int) -> bytes:
    c = zlib.compressobj(9, zlib.DEFLATED, 16 + zlib.MAX_WBITS)
    chunk = b"\0" * MIB
    return b"".join(c.compress(chunk) for _ in range(n_bytes // MIB)) + c.flush()


def many_member_bomb(members: int, each: int) -> bytes:
    one = gzip.compress(b" " * each, 9)
    return one * members  # concatenated gzip members are one valid stream


def huge_array(n: int) -> bytes:
    """A trip whose accelerometer time array holds `n` samples (and nothing else)."""
    small = orjson.loads(doc_bytes(lambda d: None))["streams"]
    head = orjson.dumps({k: small[k] for k in ("gyroscope", "gps")})[:-1]
    body = b'{"schema":"roadgrade.trip/v1","trip_id":"h","device_id":"p","streams":' + head
    body += b',"accelerometer":{"t":[' + b"0," * (n - 1) + b"0]}}}"
    return gzip.compress(body, 6)


def sensor_logger_zip(extra: dict[str, bytes], skip: tuple[str, ...] = ()) -> bytes:
    from shared_data import require_shared

    folder = require_shared("sensorlogger-android-pune")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for p in sorted(folder.glob("*.csv")):
            if p.name not in skip:
                z.write(p, p.name)
        for name, data in extra.items():
            z.writestr(name, data)
    return buf.getvalue()


def zip_bomb(member: str, n_bytes: int) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z, z.open(member, "w") as fh:
        for _ in range(n_bytes // MIB):
            fh.write(b"0" * MIB)
    return buf.getvalue()


def _pune_gyro() -> bytes:
    from shared_data import require_shared

    return (require_shared("sensorlogger-android-pune") / "Gyroscope.csv").read_bytes()


ZIP = {"Content-Type": "application/zip"}

# name -> (body builder, headers, status, text in the answer, peak memory bound in bytes)
HOSTILE: dict[str, tuple[Callable[[], bytes], dict[str, str], int, str, int]] = {
    "declared size above the cap": (
        lambda: b" " * (MAX_UPLOAD + MIB),
        JSON,
        413,
        "exceeds",
        4 * MIB,
    ),
    "gzip bomb, 1 GiB of zeros": (
        lambda: gzip_bomb(1 << 30),
        GZIP,
        413,
        "decompressed",
        3 * MAX_DECOMPRESSED,
    ),
    "gzip bomb of 20,000 members": (
        lambda: many_member_bomb(20_000, 1 << 10),
        GZIP,
        413,
        "decompressed",
        3 * MAX_DECOMPRESSED,
    ),
    "JSON nested 200,000 deep": (
        lambda: b"[" * 200_000 + b"]" * 200_000,
        JSON,
        400,
        "JSON",
        8 * MIB,
    ),
    "nesting inside the streams": (
        lambda: doc_bytes(_set("streams.gps", {"t": [[[[[[[[]]]]]]]]})),
        JSON,
        422,
        "flat array of numbers",
        8 * MIB,
    ),
    # 14 MB of "0," under the 16 MiB cap: JSON -> a Python list -> float64 costs ~16 bytes per
    # 2-byte sample; the bound is a multiple of the cap (docs/service.md, "Limits")
    "an array of 7 million samples": (
        lambda: huge_array(7_000_000),
        GZIP,
        422,
        "required array is missing",
        20 * MAX_DECOMPRESSED,
    ),
    "NaN literal": (
        lambda: doc_bytes(lambda d: None).replace(b'"x":[', b'"x":[NaN,', 1),
        JSON,
        400,
        "JSON",
        8 * MIB,
    ),
    "a number that overflows to infinity": (
        lambda: doc_bytes(lambda d: None).replace(b'"x":[', b'"x":[1e999,', 1),
        JSON,
        400,
        "infinity",
        8 * MIB,
    ),
    "a fifth of a stream null": (
        lambda: doc_bytes(
            _set(
                "streams.accelerometer.x",
                lambda v: [None if i % 5 == 0 else x for i, x in enumerate(v)],
            )
        ),
        JSON,
        422,
        "NaN or infinite",
        8 * MIB,
    ),
    "latitude 91": (
        lambda: doc_bytes(_set("streams.gps.lat", lambda v: [91.0] * len(v))),
        JSON,
        422,
        "out of range",
        8 * MIB,
    ),
    "unequal array lengths": (
        lambda: doc_bytes(_set("streams.accelerometer.x", lambda v: v[:-7])),
        JSON,
        422,
        "has 1993 values",
        8 * MIB,
    ),
    "IMU and GNSS on two clocks": (lambda: doc_bytes(_two_clocks), JSON, 422, "one clock", 8 * MIB),
    "time stamps in minutes": (
        lambda: doc_bytes(
            lambda d: [s.update(t=[v / 60.0 for v in s["t"]]) for s in d["streams"].values()]
        ),
        JSON,
        422,
        "at least 30 s",
        8 * MIB,
    ),
    "Sensor Logger zip: a climbing member stands in for Gyroscope.csv": (
        lambda: sensor_logger_zip({"../../Gyroscope.csv": _pune_gyro()}, skip=("Gyroscope.csv",)),
        ZIP,
        422,
        "no gyroscope",
        6 * MAX_DECOMPRESSED,
    ),
    "Sensor Logger zip bomb": (
        lambda: zip_bomb("Gyroscope.csv", 512 << 20),
        ZIP,
        422,
        "zip bomb",
        8 * MIB,
    ),
}


@pytest.mark.parametrize("name", list(HOSTILE))
def test_hostile_upload_gets_its_4xx_in_bounded_memory_and_time(
    capped: tuple[LiveServer, str], name: str
) -> None:
    build, headers, status, text, max_peak = HOSTILE[name]
    body = build()
    srv, token = capped
    with srv.client(token) as dev:
        dev.get("/v1/trips/warm-up")  # the connection and the auth path are warm
        tracemalloc.start()
        try:
            t0 = time.monotonic()
            r = dev.post("/v1/trips", content=body, headers=headers)
            elapsed = time.monotonic() - t0
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
    assert r.status_code == status, (name, r.text[:300])
    assert text in r.text, (name, r.text[:300])
    assert "Traceback" not in r.text
    # a bound against hangs, not a speed target: ~1-6 s alone under tracemalloc (which slows
    # Python ~3x), 11.6 s once on the 2-core machine with an evaluation running beside it
    assert elapsed < 30.0, (name, elapsed)
    print(f"{name}: {r.status_code} in {elapsed:.2f} s, peak {peak / MIB:.1f} MiB")
    assert peak < max_peak, (name, f"{peak / MIB:.1f} MiB")


def test_an_oversized_chunked_upload_is_cut_at_the_cap(capped: tuple[LiveServer, str]) -> None:
    """No Content-Length: the body is counted while it streams and refused at the cap; the
    server holds at most the cap (plus one chunk) in memory, however much the client sends."""
    srv, token = capped
    sent = 0

    def chunks() -> Iterator[bytes]:
        nonlocal sent
        while sent < 64 * MIB:
            sent += 64 << 10
            yield b" " * (64 << 10)

    tracemalloc.start()
    try:
        try:
            with srv.client(token) as dev:
                status = dev.post("/v1/trips", content=chunks(), headers=JSON).status_code
        except (httpx.WriteError, httpx.RemoteProtocolError, httpx.ReadError):
            status = -1  # the server answered 413 and closed while the client still sent
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert status in (413, -1)
    assert sent < 64 * MIB  # the client was stopped long before its 64 MiB
    assert peak < 3 * MAX_UPLOAD, f"{peak / MIB:.1f} MiB"


def test_time_stamps_in_milliseconds_are_the_documented_repair(
    capped: tuple[LiveServer, str],
) -> None:
    """The one 'wrong unit' the parser repairs instead of refusing (unambiguous by magnitude,
    docs/service.md): the trip is accepted and stored as sent; processing converts it."""
    from app.processing.decode import decode_upload
    from app.trips.parse import TripLimits

    body = doc_bytes(
        lambda d: [s.update(t=[v * 1000.0 for v in s["t"]]) for s in d["streams"].values()]
    )
    srv, token = capped
    with srv.client(token) as dev:
        r = dev.post("/v1/trips", content=body, headers=JSON)
    assert r.status_code == 202, r.text
    trip = decode_upload(body, "application/json", "identity", TripLimits()).trip
    assert trip.gps.t_s[0] == pytest.approx(1_700_000_000.0)
    assert any("milliseconds" in n for n in trip.notes)


# --- 3. a hostile barometer: the trip is accepted, processed as without it, and noted --------


def _barometer(value: Callable[[list[float]], Any]) -> Callable[[dict[str, Any]], None]:
    def edit(doc: dict[str, Any]) -> None:
        t = doc["streams"]["accelerometer"]["t"][::10]
        doc["streams"]["barometer"] = value(t)

    return edit


HOSTILE_BAROMETERS: dict[str, tuple[Callable[[dict[str, Any]], None], str]] = {
    "all zeros": (
        _barometer(lambda t: {"t": t, "pressure": [0.0] * len(t)}),
        "streams.barometer.pressure: 200 of 200 values are 0",
    ),
    "not an object": (
        _barometer(lambda t: "1013 hPa"),
        "streams.barometer: must be an object with t and pressure arrays, got str",
    ),
    "lengths differ": (
        _barometer(lambda t: {"t": t, "pressure": [1000.0] * (len(t) - 1)}),
        "streams.barometer.pressure: has 199 values but streams.barometer.t has 200",
    ),
    "nested garbage": (
        _barometer(lambda t: {"t": [{"a": [1]}] * len(t), "pressure": [[1000.0]] * len(t)}),
        "streams.barometer.t: must be a flat array of numbers",
    ),
    "time backwards": (
        _barometer(lambda t: {"t": t[::-1], "pressure": [1000.0 + i for i in range(len(t))]}),
        "streams.barometer.t: time goes backwards",
    ),
    "another clock": (
        _barometer(lambda t: {"t": [v - 1e6 for v in t], "pressure": [1000.0] * len(t)}),
        "all streams must share one clock",
    ),
}


@pytest.fixture(scope="module")
def processing(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[LiveServer, str]]:
    """The API with its in-process worker, so that uploads are processed."""
    srv = sqlite_server(
        tmp_path_factory, "processing", worker="inprocess", rate_limit_uploads_per_min=0
    )
    _, token = srv.new_device("barometer")
    yield srv, token
    srv.stop()


def _finished(dev: httpx.Client, trip_id: str) -> dict[str, Any]:
    deadline = time.monotonic() + 60.0
    while True:
        r = dev.get(f"/v1/trips/{trip_id}")
        assert r.status_code == 200, r.text
        if r.json()["status"] in ("processed", "rejected"):
            return dict(r.json())
        assert time.monotonic() < deadline, r.text
        time.sleep(0.1)


@pytest.mark.parametrize("name", list(HOSTILE_BAROMETERS))
def test_a_hostile_barometer_is_dropped_with_a_note_never_refused(
    processing: tuple[LiveServer, str], name: str
) -> None:
    edit, note = HOSTILE_BAROMETERS[name]
    srv, token = processing

    def renamed(doc: dict[str, Any]) -> None:
        edit(doc)
        doc["trip_id"] = f"baro-{name}"

    body = doc_bytes(renamed)
    clean = doc_bytes(lambda d: d.update(trip_id=f"clean-{name}"))
    with srv.client(token) as dev:
        for payload, headers in ((body, JSON), (gzip.compress(body), GZIP)):
            r = dev.post("/v1/trips", content=payload, headers=headers)
            assert r.status_code == 202, r.text
        assert dev.post("/v1/trips", content=clean, headers=JSON).status_code == 202
        got = _finished(dev, f"baro-{name}")
        without = _finished(dev, f"clean-{name}")
    # the trip fares exactly as it does without the barometer, and says what was dropped
    assert (got["status"], got.get("reason")) == (without["status"], without.get("reason"))
    # ...and the garbage never drags the offset
    assert got["summary"]["offset_deg"] == without["summary"]["offset_deg"]
    baro_notes = [n for n in got["summary"]["notes"] if n.startswith("streams.barometer")]
    assert len(baro_notes) == 1 and note in baro_notes[0], got["summary"]["notes"]
    assert baro_notes[0].endswith(
        "the optional barometer stream is dropped (the trip is used without it)"
    )
