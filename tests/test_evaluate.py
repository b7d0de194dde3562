"""A small evaluation end to end: the report's files exist and results.json holds the numbers
the page shows."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import orjson
import pytest


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("report")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "app",
            "evaluate",
            "--scenario",
            "small",
            "--seeds",
            "5",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr
    return out


def test_report_files_exist(report: Path) -> None:
    for name in (
        "index.html",
        "results.json",
        "fig12a_ae_cdf.png",
        "fig12b_ge_cdf.png",
        "table1_thresholds.png",
        "fig15_offset.png",
        "fig17_aggregation.png",
        "fig11_profiles.png",
        "levels_heights.png",
    ):
        p = report / name
        assert p.exists() and p.stat().st_size > 1000, name
    page = (report / "index.html").read_text()
    # self-contained: every figure is inlined, nothing is fetched
    assert page.count("data:image/png;base64,") >= 6
    assert "http://" not in page and "https://" not in page


def test_results_hold_the_numbers_shown(report: Path) -> None:
    res = orjson.loads((report / "results.json").read_bytes())
    page = (report / "index.html").read_text()
    methods = res["pooled"]["methods"]
    for name in (
        "DEM",
        "3RD",
        "Indiv-Prof",
        "Indiv-Prof-GPS",
        "Agg-Prof-Final",
        "Agg-Prof-Final-GPS",
    ):
        row = re.search(rf"<tr><td>{re.escape(name)}</td>(.*?)</tr>", page)
        assert row, name
        cells = re.findall(r"<td>([^<]*)</td>", row.group(1))
        assert cells[0] == f"{methods[name]['ae50_deg']:.3f}"
        assert cells[2] == f"{methods[name]['ae90_deg']:.3f}"
    t1 = res["worlds"][0]["table1"]
    assert [(r["acc_thresh_mps2"], r["jerk_thresh_mps3"]) for r in t1] == [
        (0.5, 0.1),
        (0.7, 0.15),
        (0.9, 0.2),
        (1.3, 0.3),
        (2.0, 0.5),
    ]
    for r in t1:
        assert f"{r['density_per_500m']:.3f}" in page


def test_the_paper_ordering_holds_on_the_small_world(report: Path) -> None:
    m = orjson.loads((report / "results.json").read_bytes())["pooled"]["methods"]
    assert m["Agg-Prof-Final"]["ae90_deg"] < m["Indiv-Prof"]["ae90_deg"] < m["DEM"]["ae90_deg"]
    assert m["Indiv-Prof"]["ae90_deg"] < m["3RD"]["ae90_deg"]


def test_the_level_variants_are_reported_with_and_without_each_height_source(report: Path) -> None:
    res = orjson.loads((report / "results.json").read_bytes())
    page = (report / "index.html").read_text()
    from app.evaluation.experiment import LEVEL_VARIANTS

    levels = res["pooled"]["levels"]
    assert list(levels) == [v.name for v in LEVEL_VARIANTS]
    for name, v in levels.items():
        row = re.search(rf"<tr><td>{re.escape(name)}</td>(.*?)</tr>", page)
        assert row, name
        cells = re.findall(r"<td>([^<]*)</td>", row.group(1))
        assert cells[1] == f"{v['Indiv-Prof']['ae90_deg']:.3f}"
    world = res["worlds"][0]["levels"]["variants"]
    # the default fits the level jointly; the paper's variant keeps the DEM offset
    assert "heights" in world["all sources (default)"]["offset_methods"]
    assert "heights" not in world["DEM only (as the paper)"]["offset_methods"]
    assert set(world["no source (no offset)"]["offset_methods"]) == {"none"}
    # the level matters: without any source the single trips are worse than with the DEM
    no_src = levels["no source (no offset)"]["Indiv-Prof"]["ae90_deg"]
    assert no_src > levels["all sources (default)"]["Indiv-Prof"]["ae90_deg"]
