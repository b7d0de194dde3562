"""End to end: `roadgrade serve` (embedded default) as a process, a simulated fleet uploaded over
HTTP, processed and aggregated in background, profiles checked against the simulator's truth."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from app.evaluation.metrics import ErrorSample

from .conftest import OPERATOR_TOKEN, World
from .helpers import free_port, world_bbox

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

PROJECT_ROOT = Path(__file__).resolve().parents[2]
# The per-bin error bounds of the published profiles on the 'small' world (4 trips): a profile
# that followed the DEM or noise rather than the road would miss them by far.
MAX_MEDIAN_ABS_ERROR_DEG = 1.0
MAX_P90_ABS_ERROR_DEG = 3.0


@pytest.fixture
def served(tmp_path: Path, small_world: World):  # type: ignore[no-untyped-def]
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROADGRADE_")}
    env.update(
        ROADGRADE_OPERATOR_TOKENS=OPERATOR_TOKEN,
        ROADGRADE_DEM=str(small_world.dem_path),
        ROADGRADE_MIN_DEVICES="1",
        ROADGRADE_AGGREGATION_INTERVAL_S="1",
        PYTHONPATH=str(PROJECT_ROOT),
    )
    log = (tmp_path / "serve.log").open("wb")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "from app.cli import main; main()",
            "serve",
            "--port",
            str(port),
            "--data-dir",
            str(tmp_path / "var"),
        ],
        cwd=tmp_path,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while True:
        try:
            if httpx.get(f"{base}/healthz", timeout=1).status_code == 200:
                break
        except httpx.TransportError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError((tmp_path / "serve.log").read_text())
        time.sleep(0.2)
    yield base, tmp_path / "var"
    proc.terminate()
    proc.wait(30)


def test_fleet_over_http_matches_truth(served: tuple[str, Path], small_world: World) -> None:
    base, data_dir = served
    assert (data_dir / "roadgrade.db").exists()  # the embedded SQLite database
    op = httpx.Client(
        base_url=base, headers={"Authorization": f"Bearer {OPERATOR_TOKEN}"}, timeout=60
    )
    r = op.post(
        "/v1/admin/roads",
        content=small_world.roads_bytes,
        headers={"Content-Type": "application/geo+json"},
    )
    assert r.status_code == 201
    tokens: dict[str, str] = {}
    trip_ids = []
    t0 = time.monotonic()
    for path in small_world.trip_paths:
        trip_id = path.name.split(".")[0]
        phone = small_world.device_of[trip_id]
        if phone not in tokens:
            tokens[phone] = op.post("/v1/admin/devices", json={"label": phone}).json()["token"]
        r = httpx.post(
            f"{base}/v1/trips",
            content=path.read_bytes(),
            timeout=60,
            headers={
                "Authorization": f"Bearer {tokens[phone]}",
                "Content-Type": "application/json",
                "Content-Encoding": "gzip",
            },
        )
        assert r.status_code == 202 and r.json()["status"] == "queued"
        trip_ids.append(trip_id)
    # every upload answered before its processing was done (processing is in background)
    upload_s = time.monotonic() - t0
    while True:
        counts = op.get("/v1/admin/stats").json()["trips"]
        if counts["queued"] == counts["processing"] == 0:
            break
        assert time.monotonic() - t0 < 300, counts
        time.sleep(0.5)
    assert counts["processed"] == len(trip_ids), counts
    assert upload_s < time.monotonic() - t0
    job = op.post("/v1/admin/aggregations").json()
    while (state := op.get(f"/v1/admin/aggregations/{job['job_id']}").json())["status"] in (
        "queued",
        "running",
    ):
        time.sleep(0.3)
    assert state["status"] == "succeeded"

    fc = httpx.get(
        f"{base}/v1/segments", params={"bbox": world_bbox(small_world), "limit": 1000}, timeout=60
    ).json()
    assert fc["numberReturned"] >= 1
    sample = ErrorSample()
    for f in fc["features"]:
        seg = httpx.get(f"{base}/v1/segments/{f['id']}", timeout=60).json()
        props = seg["properties"]
        assert props["n_trips"] >= 1 and props["n_devices"] >= 1
        prof = props["profile"]
        grade = np.array([np.nan if v is None else v for v in prof["grade_deg"]])
        dist = np.arange(grade.size) * prof["step_m"]
        coords = np.array(seg["geometry"]["coordinates"])
        truth = small_world.truth.segment_grade(props["road_id"], coords, dist)
        assert (np.isfinite(grade) & np.isfinite(truth)).mean() > 0.5, f["id"]
        sample.add(grade, truth, prof["step_m"])
    summary = sample.summary()
    assert summary["ae50_deg"] is not None and summary["evaluated_m"] > 500
    assert summary["ae50_deg"] < MAX_MEDIAN_ABS_ERROR_DEG, summary
    assert summary["ae90_deg"] < MAX_P90_ABS_ERROR_DEG, summary
    # a device reads its own trip's summary
    first = trip_ids[0]
    token = tokens[small_world.device_of[first]]
    summary = httpx.get(
        f"{base}/v1/trips/{first}", headers={"Authorization": f"Bearer {token}"}
    ).json()["summary"]
    assert summary["segments_covered"] >= 1 and summary["anchors_found"] > 0
    assert summary["calibration_quality"] is not None
    # which height sources carried the trip's level, and its standard error (issue 9)
    assert summary["offset_method"] == "heights", summary["notes"]
    assert "gnss" in summary["level_sources"] and summary["offset_se_deg"] is not None
    assert summary["offset_se_deg"] < 0.5


def test_demo_command_runs_end_to_end(tmp_path: Path) -> None:
    """`roadgrade demo --exit`: simulate, serve, upload over HTTP, aggregate, accuracy table."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROADGRADE_")}
    env.update(PYTHONPATH=str(PROJECT_ROOT), COLUMNS="120")
    out = subprocess.run(
        [
            sys.executable,
            "-c",
            "from app.cli import main; main()",
            "demo",
            "--exit",
            "--port",
            str(free_port()),
            "--data-dir",
            str(tmp_path / "demo"),
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "processed 8, rejected 0" in out.stdout
    overall = [line for line in out.stdout.splitlines() if "│ all" in line]
    assert overall, out.stdout
    ae50 = float(overall[0].split("│")[-3])
    assert ae50 < MAX_MEDIAN_ABS_ERROR_DEG
    assert "/docs" in out.stdout
