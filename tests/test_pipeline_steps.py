"""The per-trip stage as named steps: every step runs and is timed under its name, a step can
be inserted without touching the others, and running steps out of order fails loudly."""

from __future__ import annotations

import pytest
from synthetic import straight_path, synthetic_doc

from app.estimation.params import EstimationParams
from app.estimation.pipeline import (
    PIPELINE,
    TripState,
    align_phone,
    estimate_trip,
    fit_offset,
    resample,
    run_steps,
)
from app.trips import Trip, parse_trip


@pytest.fixture(scope="module")
def trip() -> Trip:
    doc, _ = synthetic_doc(straight_path(2.0, length_m=1000.0, stops_m=(400.0,)), seed=3)
    return parse_trip(doc)


def test_every_step_runs_once_and_is_timed_under_its_name(trip: Trip) -> None:
    names = [step.__name__ for step in PIPELINE]
    assert len(set(names)) == len(names)
    res = estimate_trip(trip)
    assert res.status == "processed", res.reason
    assert list(res.stage_seconds) == names
    assert all(v >= 0.0 for v in res.stage_seconds.values())


def test_a_step_inserted_into_the_sequence_sees_and_changes_the_state(trip: Trip) -> None:
    seen: list[float] = []

    def shift_offset(s: TripState) -> TripState:
        """A stand-in for a new step after the offset fit: it reads and replaces the offset."""
        seen.append(s.offset_deg)
        s.offset_deg, s.offset_method = s.offset_deg + 0.5, "shifted"
        return s

    i = PIPELINE.index(fit_offset) + 1
    steps = (*PIPELINE[:i], shift_offset, *PIPELINE[i:])
    state = run_steps(TripState(trip, EstimationParams()), steps)
    assert seen == [0.0]  # no DEM: fit_offset gave 0
    assert state.offset_deg == 0.5 and state.offset_method == "shifted"
    assert "shift_offset" in state.stage_seconds


def test_a_step_run_before_its_inputs_exist_fails_loudly(trip: Trip) -> None:
    with pytest.raises(AttributeError, match="speed_mps"):
        run_steps(TripState(trip, EstimationParams()), (resample, align_phone))


def test_grids_from_a_config_file_stay_tuples() -> None:
    p = EstimationParams.from_dict({"suspension": {"damping_grid": [0.3, 0.5]}})
    assert p.suspension.damping_grid == (0.3, 0.5)
    hash(p)  # frozen parameters stay hashable
