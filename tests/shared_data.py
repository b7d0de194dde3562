"""Where the read-only real test data lives (../shared/data of the workplace).

Looked up, in order: $ROADGRADE_SHARED_DATA, ../shared/data next to this checkout, and the
workplace's /work/shared/data (a CI clone lives elsewhere). Tests skip with a clear reason only
when none exists (outside the workplace); with CI=true a missing folder fails them instead.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest


def shared_data_dir() -> Path | None:
    candidates = []
    env = os.environ.get("ROADGRADE_SHARED_DATA")
    if env:
        candidates.append(Path(env))
    repo = Path(__file__).resolve().parents[1]
    candidates += [repo.parent / "shared" / "data", Path("/work/shared/data")]
    for c in candidates:
        if (c / "README.md").exists():
            return c
    return None


def require_shared(relative: str) -> Path:
    """Path of a file or folder under the shared data; skip (or fail in CI) when absent."""
    root = shared_data_dir()
    if root is None:
        msg = "the shared real-data folder (../shared/data) is absent; set ROADGRADE_SHARED_DATA"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    path = root / relative
    assert path.exists(), f"{path} is missing from the shared data folder"
    return path
