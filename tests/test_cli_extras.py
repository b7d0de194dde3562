"""Install what you use: the batch commands run on the core dependencies alone, and a command
that needs the service extra says so in one line when it is missing.

Each command runs in a subprocess whose import system refuses the service's libraries, as on
an installation of `pip install roadgrade` without the `service` extra.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import orjson
import pytest

SERVICE_LIBRARIES = (
    "fastapi",
    "starlette",
    "uvicorn",
    "pydantic_settings",
    "sqlalchemy",
    "geoalchemy2",
    "alembic",
    "psycopg",
    "celery",
    "redis",
    "httpx",
    "mapbox_vector_tile",
    "morecantile",
)

_WITHOUT_SERVICE = textwrap.dedent(
    """
    import sys

    BLOCKED = set(sys.argv[1].split(","))

    class NotInstalled:
        def find_spec(self, name, path=None, target=None):
            if name.partition(".")[0] in BLOCKED:
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None

    sys.meta_path.insert(0, NotInstalled())
    sys.argv = ["roadgrade", *sys.argv[2:]]
    from app.cli import main

    main()
    """
)


def roadgrade_without_service(*args: str) -> subprocess.CompletedProcess[str]:
    blocked = ",".join(SERVICE_LIBRARIES)
    return subprocess.run(
        [sys.executable, "-c", _WITHOUT_SERVICE, blocked, *args],
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_estimate_runs_without_the_service_extra(small_world, tmp_path: Path) -> None:
    _, world = small_world
    trip = sorted((world / "trips").glob("*.json.gz"))[0]
    out = tmp_path / "grades.geojson"
    proc = roadgrade_without_service(
        "estimate",
        "--roads",
        str(world / "roads.geojson"),
        "--dem",
        str(world / "dem.tif"),
        "--out",
        str(out),
        str(trip),
    )
    assert proc.returncode == 0, proc.stderr
    assert orjson.loads(out.read_bytes())["features"]


@pytest.mark.parametrize(
    "args", [("serve",), ("demo", "--exit"), ("admin", "migrate")], ids=["serve", "demo", "admin"]
)
def test_service_commands_name_the_missing_extra_in_one_line(args: tuple[str, ...]) -> None:
    proc = roadgrade_without_service(*args)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert f"`roadgrade {args[0]}` needs the service extra" in lines[0]
    assert "pip install 'roadgrade[service]'" in lines[0]
