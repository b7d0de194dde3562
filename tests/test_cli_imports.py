"""The command line pays only for what a command uses: each path below runs in a fresh
interpreter, and the modules it must not have loaded are checked in its `sys.modules` at exit
(what is imported, not how long it takes, so the test does not depend on the machine)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import orjson
import pytest

SERVICE = ("fastapi", "starlette", "uvicorn", "sqlalchemy", "celery", "redis", "httpx")
# scipy.stats alone takes 1-2 s to import; the numeric libraries are for commands that compute
NUMERIC = ("numpy", "scipy", "shapely", "pyproj", "rasterio", "osmium")
# scipy 1.17's array-API layer makes these slow to import (scipy.signal alone 0.8-1.3 s)
HEAVY_SCIPY = (
    "scipy.signal",
    "scipy.stats",
    "scipy.special",
    "scipy.ndimage",
    "scipy.spatial",
    "scipy.interpolate",
    "scipy.optimize",
    "scipy.fft",
)

_PROBE = textwrap.dedent(
    """
    import atexit, sys

    def report():
        sys.__stdout__.write("\\nLOADED " + " ".join(sorted(sys.modules)) + "\\n")

    atexit.register(report)
    sys.argv = ["roadgrade", *sys.argv[1:]]
    from app.cli import main

    main()
    """
)


def loaded_by(*args: str) -> set[str]:
    """The top-level and dotted module names loaded by `roadgrade ARGS` (run to its end)."""
    env = {k: v for k, v in os.environ.items() if k != "TYPER_USE_RICH"}
    env["ROADGRADE_NO_FAST_EXIT"] = "1"  # the probe reports at exit, which os._exit skips
    proc = subprocess.run(
        [sys.executable, "-c", _PROBE, *args],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert proc.returncode in (0, 2), proc.stderr
    assert "\nLOADED " in proc.stdout, proc.stdout  # the probe did report
    line = proc.stdout.rpartition("\nLOADED ")[2]
    return set(line.split())


def assert_not_loaded(modules: set[str], forbidden: tuple[str, ...]) -> None:
    found = sorted(m for m in forbidden if m in modules)
    assert not found, f"imported although not needed: {found}"


@pytest.mark.parametrize("args", [(), ("--help",), ("estimate", "--help"), ("import", "--help")])
def test_help_loads_neither_the_service_nor_the_numeric_libraries(args: tuple[str, ...]) -> None:
    # nor rich's markdown renderer (typer's rich help), unless TYPER_USE_RICH asks for it
    assert_not_loaded(loaded_by(*args), (*SERVICE, *NUMERIC, "rich.markdown", "markdown_it"))


def test_estimate_loads_no_service_library(small_world, tmp_path: Path) -> None:
    _, world = small_world
    trip = sorted((world / "trips").glob("*.json.gz"))[0]
    out = tmp_path / "out.geojson"
    modules = loaded_by(
        "estimate", "--roads", str(world / "roads.geojson"), "--out", str(out), str(trip)
    )
    assert orjson.loads(out.read_bytes())["type"] == "FeatureCollection"
    assert_not_loaded(modules, (*SERVICE, "jinja2", "pydantic_settings", "markdown_it"))
    # nor rich's progress bar, its standard output being no terminal (app.cli.progress)
    assert_not_loaded(modules, ("rich.progress",))
    # nor the scipy subpackages that cost a second or more to import (app.estimation.filters
    # and the close-pair search stand in for them), nor pyosmium for a GeoJSON network
    assert_not_loaded(modules, (*HEAVY_SCIPY, "osmium"))


def test_parsing_and_aggregating_need_no_scipy_stats() -> None:
    """The trip parser and the truth discovery (whose chi-squared quantile used to come
    from scipy.stats, and whose catd method alone now imports scipy.special) import without
    the heavy scipy subpackages, nor the service."""
    code = (
        "import sys, app.trips.parse, app.aggregation.truth_discovery;"
        f"print(any(m in sys.modules for m in {HEAVY_SCIPY!r}), 'sqlalchemy' in sys.modules)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.split() == ["False", "False"]
