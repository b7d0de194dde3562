"""The house rules that tools can check, checked in CI: ruff (lint and format), mypy on app/
and workers/, and the import-linter contracts that keep the numeric core free of HTTP, SQL and
Celery and the API free of the workers."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize(
    "command",
    [
        ("ruff", "check", "app", "workers", "tests", "bench"),
        ("ruff", "format", "--check", "app", "workers", "tests", "bench"),
        ("lint-imports",),
        ("mypy", "app", "workers"),
    ],
    ids=["ruff-check", "ruff-format", "import-contracts", "mypy"],
)
def test_tool_is_clean(command: tuple[str, ...]) -> None:
    exe = BIN / command[0]
    assert exe.exists(), f"{exe} missing: install the dev extras (make venv)"
    proc = run(str(exe), *command[1:])
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
