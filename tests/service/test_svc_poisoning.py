"""Data poisoning: a simulated fleet plus one device that uploads fabricated traces.

The fleet is the simulator's 'small' world (4 trips by 2 phones) uploaded over HTTP to an API on
PostGIS and processed by app.processing (the code the Celery tasks run). A fifth, registered
device, "mallory", then uploads three fabricated trips: flat-lined IMU readings under a real GNSS
track, a replay of another phone's trip (time stamps moved by two days, a little noise on every
stream) and a track six times faster than the car drove. Each is rejected with its reason, which
mallory can read; the published aggregate is the clean fleet's, bin for bin, and its error
against the simulator's truth is unchanged. Without the replay check, the replay would have been
counted as a third device: enough to publish segments that only two phones drove under the
default k = 3.
"""

from __future__ import annotations

import gzip
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any

import numpy as np
import orjson
import pytest

from app.estimation import pipeline
from app.estimation.plausibility import PlausibilityParams
from app.evaluation.metrics import ErrorSample
from app.processing import aggregation
from app.processing import trips as processing_trips
from app.processing.context import ProcessingConfig, ProcessingContext
from app.settings import Settings
from app.store import TripStatus

from .conftest import LiveServer, World
from .helpers import GZIP, published, upload_fleet
from .tripdata import trip_bytes

pytestmark = [pytest.mark.postgis, pytest.mark.slow, pytest.mark.timeout(600)]


def accuracy(features: dict[str, dict[str, Any]], world: World) -> dict[str, float | None]:
    sample = ErrorSample()
    for feat in features.values():
        prof = feat["properties"]["profile"]
        grade = np.array([np.nan if v is None else v for v in prof["grade_deg"]])
        dist = np.arange(grade.size) * prof["step_m"]
        truth = world.truth.segment_grade(
            feat["properties"]["road_id"], np.array(feat["geometry"]["coordinates"]), dist
        )
        sample.add(grade, truth, prof["step_m"])
    return sample.summary()


def trip_document(world: World, index: int) -> dict[str, Any]:
    doc: dict[str, Any] = orjson.loads(gzip.decompress(world.trip_paths[index].read_bytes()))
    return doc


def without_times(features: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The features without `updated_at` (when the estimate was last written)."""
    out = {}
    for sid, feat in features.items():
        props = {k: v for k, v in feat["properties"].items() if k != "updated_at"}
        out[sid] = {**feat, "properties": props}
    return out


@pytest.fixture
def processing_ctx() -> Iterator[Callable[..., ProcessingContext]]:
    """ProcessingContext factory on a server's settings, optionally with other plausibility
    thresholds; the contexts are closed at the end."""
    contexts: list[ProcessingContext] = []

    def make(srv: LiveServer, **plausibility: float) -> ProcessingContext:
        ctx = ProcessingContext.from_settings(srv.settings)
        if plausibility:
            config = replace(
                ctx.config, plausibility=replace(ctx.config.plausibility, **plausibility)
            )
            ctx = ProcessingContext(ctx.db, config)
        contexts.append(ctx)
        return ctx

    yield make
    for ctx in contexts:
        ctx.close()


# --- the fabricated trips --------------------------------------------------------------------


def flatlined(doc: dict[str, Any], trip_id: str) -> dict[str, Any]:
    """A real GNSS track with an IMU that reports one reading throughout."""
    out = dict(doc, trip_id=trip_id, device_id="mallory-phone")
    streams = dict(doc["streams"])
    acc, gyr = streams["accelerometer"], streams["gyroscope"]
    n, m = len(acc["t"]), len(gyr["t"])
    streams["accelerometer"] = {"t": acc["t"], "x": [0.3] * n, "y": [0.2] * n, "z": [9.79] * n}
    streams["gyroscope"] = {"t": gyr["t"], "x": [0.0] * m, "y": [0.0] * m, "z": [0.0] * m}
    out["streams"] = streams
    return out


def replayed(doc: dict[str, Any], trip_id: str, seed: int = 1) -> dict[str, Any]:
    """Another phone's trip under a new id: every time stamp two days later, noise of the size
    of a phone's own sensor noise added to every reading and 0.2 m to every position."""
    rng = np.random.default_rng(seed)
    shift_s = 2 * 86_400.0

    def noisy(values: list[float], sigma: float) -> np.ndarray:
        a = np.asarray(values, dtype=float)
        return a + rng.normal(0.0, sigma, a.size)

    streams: dict[str, Any] = {}
    for name, stream in doc["streams"].items():
        s = dict(stream)
        s["t"] = np.asarray(stream["t"], dtype=float) + shift_s
        if name == "accelerometer":
            s.update({k: noisy(stream[k], 0.02) for k in "xyz"})
        elif name == "gyroscope":
            s.update({k: noisy(stream[k], 0.002) for k in "xyz"})
        elif name == "gps":
            s["lat"] = noisy(stream["lat"], 2e-6)
            s["lon"] = noisy(stream["lon"], 2e-6)
        streams[name] = s
    return dict(doc, trip_id=trip_id, device_id="mallory-phone", streams=streams)


def too_fast(doc: dict[str, Any], trip_id: str, factor: float = 6.0) -> dict[str, Any]:
    """The track stretched `factor` times around its first fix, in the same time."""
    gps = dict(doc["streams"]["gps"])
    lat = np.asarray(gps["lat"], dtype=float)
    lon = np.asarray(gps["lon"], dtype=float)
    gps["lat"] = lat[0] + factor * (lat - lat[0])
    gps["lon"] = lon[0] + factor * (lon - lon[0])
    if gps.get("speed") is not None:
        gps["speed"] = [None if v is None else factor * v for v in gps["speed"]]
    streams = dict(doc["streams"], gps=gps)
    return dict(doc, trip_id=trip_id, device_id="mallory-phone", streams=streams)


# --- the test --------------------------------------------------------------------------------


def test_a_fabricating_device_is_caught_and_the_aggregate_keeps_the_fleets_accuracy(
    server_factory: Callable[..., LiveServer],
    pg_clean_url: str,
    small_world: World,
    processing_ctx: Callable[..., ProcessingContext],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    srv = server_factory(pg_clean_url, min_devices=1, dem=small_world.dem_path)
    ctx = processing_ctx(srv)
    _, fleet_ids = upload_fleet(srv, small_world)
    for trip_id in fleet_ids:
        assert processing_trips.process_stored_trip(ctx, trip_id) == "processed"
    aggregation.aggregate_dirty(ctx)
    clean = published(srv, small_world)
    clean_accuracy = accuracy(clean, small_world)
    assert clean and clean_accuracy["evaluated_m"] > 500

    # mallory: a registered device, three fabricated trips
    _, mallory = srv.new_device("mallory")
    fabricated = {
        "mallory-flat": (flatlined(trip_document(small_world, 0), "mallory-flat"), "constant"),
        "mallory-replay": (replayed(trip_document(small_world, 1), "mallory-replay"), "replay"),
        "mallory-fast": (too_fast(trip_document(small_world, 2), "mallory-fast"), "faster than"),
    }
    with srv.client(mallory) as dev:
        for doc, _ in fabricated.values():
            r = dev.post("/v1/trips", content=trip_bytes(doc, compress=True), headers=GZIP)
            assert r.status_code == 202, r.text
    for trip_id in fabricated:
        assert processing_trips.process_stored_trip(ctx, trip_id) == "rejected", trip_id
    with srv.client(mallory) as dev:
        for trip_id, (_, why) in fabricated.items():
            status = dev.get(f"/v1/trips/{trip_id}").json()
            assert status["status"] == "rejected" and why in status["reason"], status
            # the reason never names the trip that was copied (another device's)
            assert all(t not in status["reason"] for t in fleet_ids)

    # nothing of mallory reached the aggregate: the same profiles, the same accuracy
    stats = aggregation.aggregate_dirty(ctx)
    assert stats.updated == 0
    poisoned = published(srv, small_world)
    assert poisoned == clean
    assert accuracy(poisoned, small_world) == clean_accuracy

    # Counterfactual: with the replay check switched off, the replay is counted as a third
    # device on the segments the copied trip drove (and so published under k = 3).
    lax = processing_ctx(srv, replay_min_similarity=2.0)
    assert processing_trips.process_stored_trip(lax, "mallory-replay", force=True) == "processed"
    aggregation.aggregate_dirty(lax)
    counted = published(srv, small_world)
    before = {s: f["properties"]["n_devices"] for s, f in clean.items()}
    after = {s: f["properties"]["n_devices"] for s, f in counted.items()}
    grown = [s for s in after if after[s] > before.get(s, 0)]
    assert grown and all(after[s] == before.get(s, 0) + 1 for s in grown)
    assert any(after[s] >= 3 > before.get(s, 0) for s in grown), (before, after)
    with srv.client(mallory) as dev:
        assert dev.get("/v1/trips/mallory-replay").json()["status"] == TripStatus.PROCESSED
    # ... and a reprocess with the check on rejects it again, before the core runs, and
    # restores the clean aggregate
    core_runs: list[str] = []
    monkeypatch.setattr(
        pipeline, "estimate_trip", lambda trip, *a, **k: core_runs.append(trip.trip_id)
    )
    assert processing_trips.process_stored_trip(ctx, "mallory-replay", force=True) == "rejected"
    assert core_runs == []
    monkeypatch.undo()
    aggregation.aggregate_dirty(ctx)
    assert without_times(published(srv, small_world)) == without_times(clean)


def test_plausibility_thresholds_come_from_the_settings() -> None:
    settings = Settings.build(plausibility_max_speed_mps=40.0, plausibility_replay_similarity=0.8)
    config = ProcessingConfig.from_settings(settings)
    assert config.plausibility == replace(
        PlausibilityParams(), max_speed_mps=40.0, replay_min_similarity=0.8
    )
