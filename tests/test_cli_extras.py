"""Install what you use: a command that needs the service extra says so in one line when it
is missing (the batch commands running without it is tested in test_cli_estimate.py)."""

from __future__ import annotations

import pytest
from without_service import roadgrade_without_service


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


def test_the_service_image_installs_the_service_extra() -> None:
    from pathlib import Path

    dockerfile = (Path(__file__).resolve().parents[1] / "Dockerfile").read_text()
    installs = [line for line in dockerfile.splitlines() if "pip install" in line]
    assert installs and all("[service]" in line for line in installs), installs
