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
    proc = subprocess.run(
        [sys.executable, "-c", _PROBE, *args],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert proc.returncode in (0, 2), proc.stderr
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


def test_parsing_and_aggregating_need_no_scipy_stats() -> None:
    """The trip parser and the truth discovery (whose chi-squared quantile used to come
    from scipy.stats) import without it; scipy.signal, which the estimation's filters use,
    still loads it (scipy's peak finding), which is why the estimate run above may have it."""
    code = (
        "import sys, app.trips.parse, app.aggregation.truth_discovery;"
        "print('scipy.stats' in sys.modules, 'sqlalchemy' in sys.modules)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.split() == ["False", "False"]
