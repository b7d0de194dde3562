"""Checks that must run in a fresh interpreter: a fork needs a process with no other thread,
which a test session (with its fixtures' threads) does not promise."""

from __future__ import annotations

import subprocess
import sys


def assert_check_passes(script: str, *args: str, timeout_s: float = 300) -> None:
    """Run `script` (``python -c``) with `args`; it must exit 0 having printed exactly "ok"."""
    proc = subprocess.run(
        [sys.executable, "-c", script, *args], capture_output=True, text=True, timeout=timeout_s
    )
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr
