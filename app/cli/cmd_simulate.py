"""`roadgrade simulate`: write a simulated world and fleet in the contract's formats."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from app.cli import app
from app.cli.progress import progress_bar


@app.command("simulate")
def simulate_cmd(
    out: Annotated[Path, typer.Option("--out", help="Output folder.")],
    scenario: Annotated[
        str, typer.Option(help="paper | gps | hard | crowd | situations | small | demo")
    ] = "paper",
    seed: Annotated[int, typer.Option(help="Random seed (worlds and fleets differ per seed).")] = 1,
) -> None:
    """Simulate a road world and a fleet of phone trips on it.

    Writes OUT/roads.geojson, OUT/dem.tif, OUT/trips/*.json.gz (roadgrade.trip/v1) and
    OUT/truth.json. Example: roadgrade simulate --scenario paper --seed 3 --out world/
    """
    from app.simulation import get_scenario
    from app.simulation.fleet import generate, write_world

    sc = get_scenario(scenario)
    with progress_bar(f"simulating {sc.name} seed {seed}", total=sc.fleet.n_trips + 1) as step:
        sim = generate(sc, seed, progress=lambda _msg: step())
        write_world(sim, out)
        step()
    typer.echo(f"wrote {len(sim.trips)} trips, roads.geojson, dem.tif and truth.json to {out}")
