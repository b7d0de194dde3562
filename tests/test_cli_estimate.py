"""End to end: `roadgrade simulate` and `roadgrade estimate` as a user runs them, the output
checked against the contract (section 4) and the truth. They run as on an installation without
the service extra (its libraries refused on import): the batch commands need the core only."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import orjson
import pytest
from without_service import roadgrade_without_service

from app.evaluation.metrics import ErrorSample
from app.roads import build_network, read_roads
from app.simulation import load_truth


def run(*args: str, ok: bool = True) -> subprocess.CompletedProcess[str]:
    proc = roadgrade_without_service(*args)
    if ok:
        assert proc.returncode == 0, proc.stderr
    return proc


def test_estimate_on_a_simulated_world_meets_the_contract_and_the_truth(
    small_world, tmp_path: Path
) -> None:
    _, world = small_world
    trips = sorted(str(p) for p in (world / "trips").glob("*.json.gz"))
    out = tmp_path / "grades.geojson"
    ind = tmp_path / "individual"
    run(
        "estimate",
        "--roads",
        str(world / "roads.geojson"),
        "--dem",
        str(world / "dem.tif"),
        "--out",
        str(out),
        "--individual",
        str(ind),
        *trips,
    )
    fc = orjson.loads(out.read_bytes())
    assert fc["type"] == "FeatureCollection" and fc["features"]
    network = build_network(read_roads(world / "roads.geojson"))
    truth = load_truth(world / "truth.json")
    errors = ErrorSample()
    for f in fc["features"]:
        props = f["properties"]
        assert f["geometry"]["type"] == "LineString"
        assert set(props) >= {"segment_id", "length_m", "n_trips", "profile"}
        prof = props["profile"]
        assert set(prof) >= {"step_m", "grade_deg"}
        grade = np.array([np.nan if v is None else v for v in prof["grade_deg"]])
        assert grade.size == int(np.floor(props["length_m"] / prof["step_m"] + 1e-9)) + 1
        seg = network.segment(props["segment_id"])
        assert np.allclose(np.asarray(f["geometry"]["coordinates"]), seg.coords_lonlat, atol=1e-7)
        x = np.arange(grade.size) * prof["step_m"]
        errors.add(grade, truth.segment_grade(seg.road_id, seg.coords_lonlat, x), prof["step_m"])
    s = errors.summary()
    print(f"\nsmall world, seed 7: Agg-Prof-Final {s}")
    assert s["coverage"] is not None and s["coverage"] > 0.85
    assert s["ae50_deg"] < 0.2 and s["ae90_deg"] < 0.45
    files = sorted(ind.glob("*.geojson"))
    assert len(files) == len(trips)
    one = orjson.loads(files[0].read_bytes())
    assert one["features"] and one["features"][0]["properties"]["n_trips"] == 1


def test_trip_only_mode_writes_one_profile_along_the_path(small_world, tmp_path: Path) -> None:
    _, world = small_world
    trip = sorted((world / "trips").glob("*.json.gz"))[0]
    out = tmp_path / "track.geojson"
    run("estimate", "--out", str(out), str(trip))
    fc = orjson.loads(out.read_bytes())
    (f,) = fc["features"]
    grade = f["properties"]["profile"]["grade_deg"]
    assert len(f["geometry"]["coordinates"]) == len(grade) > 2000
    assert sum(v is not None for v in grade) > 0.9 * len(grade)
    # what set the profile's level: the phone's own heights, with a standard error
    level = f["properties"]["level"]
    assert level["method"] == "heights" and level["offset_se_deg"] is not None
    assert "gnss" in level["sources"]


def test_bad_trip_file_is_one_clear_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"schema": "roadgrade.trip/v1", "trip_id": "x"}')
    proc = run("estimate", "--out", str(tmp_path / "o.geojson"), str(bad), ok=False)
    assert proc.returncode != 0
    assert "device_id" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_unknown_parameter_is_refused_by_name(small_world, tmp_path: Path) -> None:
    _, world = small_world
    trip = sorted((world / "trips").glob("*.json.gz"))[0]
    proc = run(
        "estimate",
        "--out",
        str(tmp_path / "o.geojson"),
        "--param",
        "anchors.acc_treshold=1",
        str(trip),
        ok=False,
    )
    assert proc.returncode != 0 and "acc_treshold" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize("args", [["--help"], ["estimate", "--help"], ["simulate", "--help"]])
def test_help_lists_examples(args: list[str]) -> None:
    proc = run(*args)
    assert "Example" in proc.stdout or "Examples" in proc.stdout
