"""The replay check runs before the core, on the raw streams: a replayed trip is rejected
without the per-trip estimation ever running for it."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest

from app.estimation import pipeline
from app.processing import trips as processing_trips
from app.processing.context import ProcessingContext

from .conftest import LiveServer, World
from .helpers import GZIP, upload_fleet
from .test_svc_poisoning import replayed, trip_document
from .tripdata import trip_bytes


def test_a_replayed_trip_is_rejected_without_running_the_estimation(
    server_factory: Callable[..., LiveServer],
    sqlite_url: str,
    small_world: World,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    srv = server_factory(sqlite_url, min_devices=1, dem=small_world.dem_path)
    ctx = ProcessingContext.from_settings(srv.settings)
    _, ids = upload_fleet(srv, small_world, n=2)
    assert processing_trips.process_stored_trip(ctx, ids[1]) == "processed"
    _, mallory = srv.new_device("mallory")
    with srv.client(mallory) as dev:
        doc = replayed(trip_document(small_world, 1), "mallory-replay")
        r = dev.post("/v1/trips", content=trip_bytes(doc, compress=True), headers=GZIP)
        assert r.status_code == 202, r.text
    calls: list[Any] = []
    original = pipeline.estimate_trip

    def counting(*args: Any, **kwargs: Any) -> Any:
        calls.append(args[0])
        return original(*args, **kwargs)

    monkeypatch.setattr(pipeline, "estimate_trip", counting)
    try:
        assert processing_trips.process_stored_trip(ctx, "mallory-replay") == "rejected"
        assert calls == []  # rejected on its fingerprint, before the core
        # the counter does count: an honest trip runs the estimation once
        assert processing_trips.process_stored_trip(ctx, ids[0]) == "processed"
        assert len(calls) == 1
    finally:
        ctx.close()
    with srv.client(mallory) as dev:
        status = dev.get("/v1/trips/mallory-replay").json()
        assert status["status"] == "rejected" and "replay" in status["reason"], status
