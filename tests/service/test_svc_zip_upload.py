"""POST /v1/trips with a Sensor Logger zip export (`Content-Type: application/zip`), through
real HTTP: the real exports of ../shared/data, and hostile archives built here (zip bombs,
climbing member names, damaged and oversized archives)."""

from __future__ import annotations

import gzip
import io
import time
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import numpy as np
import orjson
import pytest
from shared_data import require_shared

from app.importers import import_sensorlogger

from .conftest import LiveServer
from .helpers import stored_trip

ZIP = {"Content-Type": "application/zip"}


@pytest.fixture(scope="module")
def ios_zip() -> bytes:
    path = require_shared("sensorlogger-ios-waterways/SensorLogger-2025-04-28_22-04-35.zip")
    return path.read_bytes()


def zip_of(
    folder: Path, *, skip: tuple[str, ...] = (), extra: dict[str, bytes] | None = None
) -> bytes:
    """The CSVs of an export folder as a zip (what Sensor Logger's Android export holds)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for p in sorted(folder.glob("*.csv")):
            if p.name not in skip:
                z.write(p, p.name)
        for name, data in (extra or {}).items():
            z.writestr(name, data)
    return buf.getvalue()


@pytest.fixture(scope="module")
def pune_zip() -> bytes:
    return zip_of(require_shared("sensorlogger-android-pune"))


def stored(url: str, trip_id: str) -> tuple[str, dict, str]:
    raw, media, device = stored_trip(url, trip_id)
    return media, orjson.loads(gzip.decompress(raw)), device


@pytest.fixture
def device(server: LiveServer) -> Iterator[httpx.Client]:
    _, token = server.new_device()
    with server.client(token) as c:
        yield c


def test_real_ios_zip_is_converted_stored_as_json_and_idempotent(
    server_factory: Callable[..., LiveServer], db_url: str, ios_zip: bytes
) -> None:
    srv = server_factory(db_url)
    device_id, token = srv.new_device()
    expected = import_sensorlogger(ios_zip).trip
    with srv.client(token) as c:
        r = c.post("/v1/trips", content=ios_zip, headers=ZIP)
        assert r.status_code == 202, r.text
        body = r.json()
        assert body == {"trip_id": expected["trip_id"], "status": "queued", "duplicate": False}
        # the same export again: nothing new stored
        again = c.post("/v1/trips", content=ios_zip, headers=ZIP)
        assert again.status_code == 202 and again.json()["duplicate"] is True
        assert c.get(f"/v1/trips/{body['trip_id']}").json()["status"] == "queued"
    media, doc, owner = stored(db_url, body["trip_id"])
    # from here on the trip is an ordinary JSON trip (reprocessing needs no zip reader)
    assert media == "application/json" and owner == device_id
    assert doc["schema"] == "roadgrade.trip/v1"
    for name in ("accelerometer", "gyroscope", "magnetometer"):
        for key in ("t", "x", "y", "z"):
            np.testing.assert_array_equal(doc["streams"][name][key], expected["streams"][name][key])
    # the optional streams the export has travel too: the barometer, the vertical accuracy
    for key in ("t", "pressure"):
        np.testing.assert_array_equal(
            doc["streams"]["barometer"][key], expected["streams"]["barometer"][key]
        )
    np.testing.assert_array_equal(
        doc["streams"]["gps"]["vertical_accuracy"],
        expected["streams"]["gps"]["vertical_accuracy"],
    )
    notes = doc["import"]["notes"]
    assert doc["import"]["source_format"] == "sensorlogger-zip"
    assert "accelerometer: iOS sign convention negated to Android's (+z up lying flat)" in notes
    assert any("negative seconds_elapsed" in n for n in notes)  # stale samples reported
    # another device uploading the same export conflicts with the stored trip
    _, other = srv.new_device("other")
    with srv.client(other) as c:
        assert c.post("/v1/trips", content=ios_zip, headers=ZIP).status_code == 409


def test_android_zip_is_read_as_android(
    server: LiveServer, device: httpx.Client, pune_zip: bytes
) -> None:
    r = device.post("/v1/trips", content=pune_zip, headers=ZIP)
    assert r.status_code == 202, r.text
    _, doc, _ = stored(server.settings.store.resolved_database_url, r.json()["trip_id"])
    assert doc["import"]["source_format"] == "sensorlogger-zip"
    assert any("TotalAcceleration is Android-only" in n for n in doc["import"]["notes"])
    acc = np.array([doc["streams"]["accelerometer"][k] for k in "xyz"])
    assert 9.0 < np.median(np.linalg.norm(acc, axis=0)) < 10.6  # gravity included


def test_an_export_without_gyroscope_is_422_naming_it(
    device: httpx.Client, pune_zip: bytes
) -> None:
    folder = require_shared("sensorlogger-android-pune")
    r = device.post("/v1/trips", content=zip_of(folder, skip=("Gyroscope.csv",)), headers=ZIP)
    assert r.status_code == 422
    (item,) = r.json()["detail"]
    assert item["loc"] == ["body"] and item["type"] == "trip_invalid"
    assert item["msg"].startswith("no gyroscope:") and "Gyroscope.csv" in item["msg"]


def test_a_climbing_member_name_is_ignored_and_cannot_stand_in_for_a_file(
    server: LiveServer, device: httpx.Client
) -> None:
    folder = require_shared("sensorlogger-android-pune")
    gyro = (folder / "Gyroscope.csv").read_bytes()
    hostile = zip_of(folder, skip=("Gyroscope.csv",), extra={"../../Gyroscope.csv": gyro})
    r = device.post("/v1/trips", content=hostile, headers=ZIP)
    assert r.status_code == 422 and "no gyroscope" in r.text
    # with the real file present the climbing member is only noted
    ok = zip_of(folder, extra={"../../../etc/cron.d/evil.csv": b"time,x\n1,2\n"})
    r = device.post("/v1/trips", content=ok, headers=ZIP)
    assert r.status_code == 202, r.text
    _, doc, _ = stored(server.settings.store.resolved_database_url, r.json()["trip_id"])
    assert any("../../../etc/cron.d/evil.csv" in n for n in doc["import"]["notes"])


def zip_bomb(member: str, n_bytes: int) -> bytes:
    """One member of `n_bytes` zeros, deflated to about a thousandth of that, written in
    chunks so that building it costs no memory."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z, z.open(member, "w") as fh:
        chunk = b"0" * (1 << 20)
        for _ in range(n_bytes >> 20):
            fh.write(chunk)
    return buf.getvalue()


def test_a_zip_bomb_is_refused_at_once(device: httpx.Client) -> None:
    bomb = zip_bomb("Gyroscope.csv", 256 << 20)  # 256 MiB of zeros in ~250 kB
    assert len(bomb) < 1 << 20
    t0 = time.monotonic()
    r = device.post("/v1/trips", content=bomb, headers=ZIP)
    elapsed = time.monotonic() - t0
    assert r.status_code == 422, r.text
    assert "Gyroscope.csv" in r.text and "zip bomb" in r.text
    assert elapsed < 5.0  # refused from the archive's directory, before inflating


def test_size_caps_apply_to_the_zip_and_to_what_it_holds(
    server_factory: Callable[..., LiveServer], sqlite_url: str, pune_zip: bytes
) -> None:
    # the export's CSVs hold about 8 MB; the zip itself about 2 MB
    small = server_factory(sqlite_url, max_decompressed_bytes=3 << 20)
    _, token = small.new_device()
    with small.client(token) as c:
        r = c.post("/v1/trips", content=pune_zip, headers=ZIP)
        assert r.status_code == 422 and "3.0 MiB" in r.text, r.text
    tiny = server_factory(sqlite_url, max_upload_bytes=1 << 20)
    _, token = tiny.new_device()
    with tiny.client(token) as c:
        assert c.post("/v1/trips", content=pune_zip, headers=ZIP).status_code == 413


@pytest.mark.parametrize(
    ("body", "headers", "status"),
    [
        (b"not a zip at all", ZIP, 400),
        (b"PK\x03\x04 truncated", ZIP, 422),
        (gzip.compress(b"PK\x03\x04"), {**ZIP, "Content-Encoding": "gzip"}, 415),
    ],
)
def test_bad_zip_uploads(device: httpx.Client, body: bytes, headers: dict, status: int) -> None:
    r = device.post("/v1/trips", content=body, headers=headers)
    assert r.status_code == status, r.text


def test_the_converted_trip_is_the_uploading_devices(server: LiveServer, ios_zip: bytes) -> None:
    # Two iPhones both called "iPhone 13" must not become one source for the aggregation.
    device_id, token = server.new_device()
    with server.client(token) as c:
        r = c.post("/v1/trips", content=ios_zip, headers=ZIP)
        assert r.status_code == 202, r.text
    _, doc, _ = stored(server.settings.store.resolved_database_url, r.json()["trip_id"])
    assert doc["device_id"] == device_id
