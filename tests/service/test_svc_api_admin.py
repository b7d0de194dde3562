"""Auth and the operator endpoints through real HTTP."""

from __future__ import annotations

import gzip
from collections.abc import Callable
from typing import Any

import orjson
import pytest

from .conftest import OPERATOR_TOKEN, LiveServer
from .helpers import grid_roads
from .tripdata import trip_bytes, trip_doc

JSON = {"Content-Type": "application/json"}
GEOJSON = {"Content-Type": "application/geo+json"}


def test_auth_kinds(server: LiveServer) -> None:
    _, token = server.new_device()
    body = trip_bytes(trip_doc("auth"))
    with server.client() as anon:
        r = anon.post("/v1/trips", content=body, headers=JSON)
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
        assert anon.post("/v1/admin/devices", json={"label": "x"}).status_code == 401
        r = anon.post("/v1/trips", content=body, headers={**JSON, "Authorization": "Basic abc"})
        assert r.status_code == 401
    with server.client("not-a-token") as wrong:
        assert wrong.post("/v1/trips", content=body, headers=JSON).status_code == 401
    with server.operator as op:
        assert op.post("/v1/trips", content=body, headers=JSON).status_code == 403
    with server.client(token) as dev:
        assert dev.post("/v1/admin/devices", json={"label": "x"}).status_code == 403
        assert dev.post("/v1/admin/aggregations").status_code == 403
        assert dev.get("/v1/admin/stats").status_code == 403
        assert dev.post("/v1/trips", content=body, headers=JSON).status_code == 202


def test_device_revocation_is_immediate(server: LiveServer) -> None:
    device_id, token = server.new_device()
    with server.client(token) as dev:
        assert dev.get("/v1/trips/none").status_code == 404
        with server.operator as op:
            listed = op.get("/v1/admin/devices").json()
            assert [d["device_id"] for d in listed] == [device_id]
            assert "token" not in listed[0]
            assert op.delete(f"/v1/admin/devices/{device_id}").status_code == 204
            assert op.delete("/v1/admin/devices/dev_unknown").status_code == 404
            assert op.get("/v1/admin/devices").json()[0]["revoked_at"] is not None
        r = dev.get("/v1/trips/none")
        assert r.status_code == 401


def test_device_create_validates_label(server: LiveServer) -> None:
    with server.operator as op:
        assert op.post("/v1/admin/devices", json={}).status_code == 422
        assert op.post("/v1/admin/devices", json={"label": ""}).status_code == 422
        a = op.post("/v1/admin/devices", json={"label": "a"}).json()
        b = op.post("/v1/admin/devices", json={"label": "a"}).json()
        assert a["device_id"] != b["device_id"] and a["token"] != b["token"]


def test_road_import_geojson_gzip_and_errors(server: LiveServer) -> None:
    roads = orjson.dumps(grid_roads(4))
    with server.operator as op:
        r = op.post("/v1/admin/roads", content=roads, headers=GEOJSON)
        assert r.status_code == 201, r.text
        first = r.json()
        assert first["n_features"] == 8 and first["n_segments"] == first["n_new"] > 8
        r = op.post(
            "/v1/admin/roads",
            content=gzip.compress(roads),
            headers={**GEOJSON, "Content-Encoding": "gzip"},
        )
        again = r.json()
        assert r.status_code == 201 and again["n_new"] == 0
        assert again["n_updated"] == first["n_segments"]
        assert again["import_id"] > first["import_id"]
        bad = op.post("/v1/admin/roads", content=b'{"type": "Feature"}', headers=GEOJSON)
        assert bad.status_code == 422 and bad.json()["detail"][0]["type"] == "roads_invalid"
        assert op.post("/v1/admin/roads", content=b"{", headers=GEOJSON).status_code == 400
        assert (
            op.post(
                "/v1/admin/roads", content=roads, headers={"Content-Type": "text/csv"}
            ).status_code
            == 415
        )
        stats = op.get("/v1/admin/stats").json()
        assert stats["segments"] == first["n_segments"]


def test_road_import_osm_xml(server: LiveServer) -> None:
    osm = b"""<?xml version='1.0' encoding='UTF-8'?>
<osm version="0.6">
  <node id="1" lat="43.7000" lon="7.4000"/>
  <node id="2" lat="43.7010" lon="7.4000"/>
  <node id="3" lat="43.7020" lon="7.4000"/>
  <node id="4" lat="43.7010" lon="7.4010"/>
  <way id="10"><nd ref="1"/><nd ref="2"/><nd ref="3"/><tag k="highway" v="residential"/></way>
  <way id="11"><nd ref="2"/><nd ref="4"/><tag k="highway" v="residential"/></way>
  <way id="12"><nd ref="1"/><nd ref="4"/><tag k="highway" v="footway"/></way>
</osm>"""
    with server.operator as op:
        r = op.post("/v1/admin/roads", content=osm, headers={"Content-Type": "application/osm+xml"})
        assert r.status_code == 201, r.text
        body = r.json()
        assert body["source_format"] == "osm-xml" and body["n_features"] == 2
        assert body["n_segments"] == 3  # way 10 split at node 2, plus way 11


def test_aggregation_jobs_are_not_duplicated(server: LiveServer) -> None:
    with server.operator as op:
        assert (
            op.post(
                "/v1/admin/roads", content=orjson.dumps(grid_roads(3)), headers=GEOJSON
            ).status_code
            == 201
        )
        first = op.post("/v1/admin/aggregations")
        assert first.status_code == 202
        job = first.json()
        assert job["status"] == "queued" and job["n_segments"] > 0
        # no worker runs in this server: the job stays queued and is handed back
        again = op.post("/v1/admin/aggregations", json={})
        assert again.status_code == 202 and again.json()["job_id"] == job["job_id"]
        got = op.get(f"/v1/admin/aggregations/{job['job_id']}")
        assert got.status_code == 200 and got.json()["status"] == "queued"
        # another scope is another job
        segments = op.get("/v1/admin/stats").json()["segments"]
        assert segments > 2
        unknown = op.post("/v1/admin/aggregations", json={"segment_ids": ["nope:0"]})
        assert unknown.status_code == 422
        assert op.get("/v1/admin/aggregations/nope").status_code == 404
        assert op.post("/v1/admin/aggregations", json={"segment_ids": "x"}).status_code == 422


def upload_and_reprocess(server: LiveServer, trip_id: str) -> None:
    """A trip uploaded by a new device, then requeued by the operator (202, queued)."""
    _, token = server.new_device()
    with server.client(token) as dev:
        dev.post("/v1/trips", content=trip_bytes(trip_doc(trip_id)), headers=JSON)
    with server.operator as op:
        r = op.post(f"/v1/admin/trips/{trip_id}/reprocess")
        assert r.status_code == 202 and r.json() == {"trip_id": trip_id, "status": "queued"}


def test_reprocess(server: LiveServer) -> None:
    upload_and_reprocess(server, "rp")
    with server.operator as op:
        assert op.post("/v1/admin/trips/none/reprocess").status_code == 404


def test_reprocess_by_api_and_cli_is_one_trip_manager_call(
    server: LiveServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`POST /v1/admin/trips/{id}/reprocess` and `roadgrade admin reprocess` map their
    arguments to the same `TripManager.reprocess` (the one place a trip is requeued)."""
    from typer.testing import CliRunner

    from app.cli import _register
    from app.cli import app as cli_app
    from app.processing import queue as processing_queue
    from app.processing.jobs import PROCESS_TRIP
    from app.processing.trip_manager import TripManager

    calls: list[tuple[list[str], bool]] = []
    real = TripManager.reprocess

    def spy(self: TripManager, queue: Any, trip_ids: Any = (), *, all_trips: bool = False) -> Any:
        ids = list(trip_ids)
        calls.append((ids, all_trips))
        return real(self, queue, ids, all_trips=all_trips)

    sent: list[tuple[str, dict[str, Any]]] = []

    class Recorder:
        def send(self, name: str, **kwargs: Any) -> None:
            sent.append((name, kwargs))

        def stop(self) -> None:
            pass

    monkeypatch.setattr(TripManager, "reprocess", spy)
    monkeypatch.setattr(
        processing_queue.CeleryTaskQueue, "from_settings", classmethod(lambda cls, s: Recorder())
    )
    upload_and_reprocess(server, "rp2")
    monkeypatch.setenv("ROADGRADE_DATABASE_URL", server.settings.store.resolved_database_url)
    monkeypatch.setenv("ROADGRADE_REDIS_URL", "redis://127.0.0.1:1/0")  # never connected
    _register()
    result = CliRunner().invoke(cli_app, ["admin", "reprocess", "rp2", "nope"])
    assert result.exit_code == 0, result.output
    assert "1 trips queued" in result.output and "nope" in result.output
    assert calls == [(["rp2"], False), (["rp2", "nope"], False)]
    assert sent == [(PROCESS_TRIP, {"trip_id": "rp2", "force": True})]


def test_openapi_docs_and_health(server: LiveServer) -> None:
    with server.client() as c:
        assert c.get("/docs").status_code == 200
        spec = c.get("/openapi.json").json()
        for path in (
            "/v1/trips",
            "/v1/trips/{trip_id}",
            "/v1/segments",
            "/v1/segments/{segment_id}",
            "/v1/grade",
            "/v1/admin/roads",
            "/v1/admin/devices",
            "/v1/admin/aggregations",
            "/v1/admin/aggregations/{job_id}",
            "/v1/admin/trips/{trip_id}/reprocess",
        ):
            assert path in spec["paths"], path
        assert "application/json" in spec["paths"]["/v1/trips"]["post"]["requestBody"]["content"]
        assert c.get("/healthz").json()["status"] == "ok"


def test_production_refuses_placeholder_tokens(
    server_factory: Callable[..., LiveServer], sqlite_url: str
) -> None:
    with pytest.raises(ValueError, match="placeholder"):
        server_factory(sqlite_url, environment="production", operator_tokens=["changeme"])
    srv = server_factory(sqlite_url, environment="production", operator_tokens=[OPERATOR_TOKEN])
    with srv.operator as op:
        assert op.get("/v1/admin/stats").status_code == 200
