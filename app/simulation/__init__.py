"""A physically honest simulator of road worlds and smartphone trips on them.

`simulate(scenario, seed, out_dir)` writes roads.geojson, dem.tif, trips/*.json.gz (the
contract's `roadgrade.trip/v1`) and truth.json; `generate(scenario, seed)` returns the same in
memory. Every error model is documented in docs/simulator.md.
"""

from app.simulation.fleet import SimulatedTrip, SimulatedWorld, generate, simulate
from app.simulation.scenarios import SCENARIOS, Scenario, get_scenario
from app.simulation.truth import Truth, load_truth

__all__ = [
    "SCENARIOS",
    "Scenario",
    "SimulatedTrip",
    "SimulatedWorld",
    "Truth",
    "generate",
    "get_scenario",
    "load_truth",
    "simulate",
]
