"""Run `roadgrade` as on an installation without the `service` extra (`pip install roadgrade`):
a subprocess whose import system refuses the service's libraries."""

from __future__ import annotations

import subprocess
import sys
import textwrap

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
