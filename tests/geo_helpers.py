"""Shared test code for roads, elevation and matching: the real data folder and synthetic drives."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


def shared_data_dir() -> Path:
    """The read-only real-data folder (``ROADGRADE_SHARED_DATA`` overrides the default)."""
    env = os.environ.get("ROADGRADE_SHARED_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "shared" / "data"


def shared_file(relative: str) -> Path:
    """A file of the real-data folder; skips the test when the folder itself is absent.

    A missing file inside a present folder is a failure, not a skip.
    """
    root = shared_data_dir()
    if not root.is_dir():
        pytest.skip(f"real test data folder {root} is absent (set ROADGRADE_SHARED_DATA)")
    path = root / relative
    assert path.exists(), f"{path} is missing from the shared data folder"
    return path
