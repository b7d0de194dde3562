"""`roadgrade evaluate`: the paper's evaluation as a report (index.html, PNG, results.json)."""

from __future__ import annotations

import datetime as dt
import shlex
import sys
import tempfile
from pathlib import Path
from typing import Annotated, Any

import typer

from app.cli import app
from app.cli.progress import progress_bar


@app.command("evaluate")
def evaluate_cmd(
    out: Annotated[Path, typer.Option("--out", help="Report folder.")],
    scenario: Annotated[
        str,
        typer.Option(
            help="Simulated scenario: paper | gps | hard | crowd | situations | small | demo."
        ),
    ] = "paper",
    seeds: Annotated[
        str, typer.Option(help="Comma-separated seeds (report on seeds not used for tuning).")
    ] = "21,22,23",
    data: Annotated[
        Path | None,
        typer.Option(
            "--data",
            help="Evaluate a world and fleet on disk instead (roads, dem.tif, trips/, truth.json).",
        ),
    ] = None,
    config: Annotated[
        Path | None, typer.Option("--config", help="Parameters file (TOML or JSON).")
    ] = None,
    param: Annotated[
        list[str] | None, typer.Option("--param", help="Override a parameter: group.name=value.")
    ] = None,
) -> None:
    """Reproduce the paper's evaluation (Fig. 11-17, Table 1) with its baselines, and more.

    Example: roadgrade evaluate --scenario paper --seeds 21,22,23 --out report/
    """
    from app.estimation import filters
    from app.estimation.config import load_params
    from app.evaluation.experiment import (
        LEVEL_VARIANTS,
        combine,
        evaluate_world,
        world_from_dir,
        world_from_simulation,
    )
    from app.evaluation.report import write_report
    from app.version import ALGORITHM_VERSION

    # hundreds of trips: scipy.signal's import is paid once, its compiled recursions per trip
    filters.use_compiled_filters()

    params = load_params(config, list(param or []))
    seed_list = [int(s) for s in seeds.split(",") if s.strip()] if data is None else [0]
    per_world = []
    with tempfile.TemporaryDirectory(prefix="roadgrade-eval-") as tmp:
        for seed in seed_list:
            if data is not None:
                world = world_from_dir(data)
            else:
                world = world_from_simulation(scenario, seed, Path(tmp))
            # progress ticks: each processing pass over the fleet (main, GPS, 4 threshold
            # settings, the level variants but the default, bad source) ticks once per
            # trip, and four analysis steps
            n_steps = (
                len(world.trips) * (6 + len(LEVEL_VARIANTS) - 1)
                + (len(world.bad_source_trips) if world.bad_source_trips else 0)
                + 4
            )
            with progress_bar(f"evaluating {world.name}", total=n_steps) as step:
                per_world.append(
                    evaluate_world(world, params, progress=lambda _m: step(), seed=seed)
                )
    results: dict[str, Any] = {
        "header": {
            "command": "roadgrade " + " ".join(shlex.quote(a) for a in sys.argv[1:]),
            "description": f"scenario {scenario}, seeds {seed_list}"
            if data is None
            else f"data {data}",
            "algorithm_version": ALGORITHM_VERSION,
            "generated": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            "params": params.to_dict(),
        },
        "worlds": per_world,
        "pooled": combine(per_world),
    }
    index = write_report(results, out)
    m = results["pooled"]["methods"]
    typer.echo(f"report: {index}")
    for name in (
        "DEM",
        "3RD",
        "Indiv-Prof",
        "Indiv-Prof-GPS",
        "Agg-Prof-Final",
        "Agg-Prof-Final-GPS",
    ):
        s = m.get(name) or {}
        typer.echo(
            f"  {name:20s} AE50 {s.get('ae50_deg')}  AE90 {s.get('ae90_deg')}  "
            f"GE50 {s.get('ge50_deg')}  GE90 {s.get('ge90_deg')}"
        )
