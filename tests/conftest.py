"""Fixtures shared by the core tests: small simulated worlds, written once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.simulation.fleet import SimulatedWorld, generate, write_world


@pytest.fixture(scope="session")
def small_world(tmp_path_factory: pytest.TempPathFactory) -> tuple[SimulatedWorld, Path]:
    """The `small` scenario (2.5 km loop, 4 trips), seed 7, in memory and on disk."""
    sim = generate("small", 7)
    out = tmp_path_factory.mktemp("small-world")
    write_world(sim, out)
    return sim, out
