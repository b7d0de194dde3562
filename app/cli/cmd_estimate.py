"""`roadgrade estimate`: trips (+ roads + DEM) -> per-segment grade profiles (contract 4)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated

import orjson
import typer

from app.cli import app
from app.cli.progress import progress_bar


def _safe_name(trip_id: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", trip_id).strip("._") or "trip"


@app.command("estimate")
def estimate_cmd(
    trips: Annotated[list[Path], typer.Argument(help="Trip files (.json or .json.gz).")],
    out: Annotated[Path, typer.Option("--out", help="Output GeoJSON.")],
    roads: Annotated[
        Path | None, typer.Option("--roads", help="Road network: GeoJSON, OSM XML or PBF.")
    ] = None,
    dem: Annotated[
        Path | None, typer.Option("--dem", help="DEM: GeoTIFF, .hgt(.zip) or a folder.")
    ] = None,
    individual: Annotated[
        Path | None,
        typer.Option("--individual", help="Also write one GeoJSON per trip (Indiv-Prof) here."),
    ] = None,
    config: Annotated[
        Path | None, typer.Option("--config", help="Parameters file (TOML or JSON).")
    ] = None,
    param: Annotated[
        list[str] | None,
        typer.Option("--param", help="Override a parameter: group.name=value (repeatable)."),
    ] = None,
    method: Annotated[
        str | None, typer.Option(help="Aggregation: crh | mean | median | gtm | catd.")
    ] = None,
) -> None:
    """Estimate road grade from trip files.

    With --roads: one Feature per road segment with an aggregated profile (contract section 4).
    Without: the trip's own grade along its path (trip-only mode).

    Example: roadgrade estimate --roads roads.geojson --dem dem.tif --out out.geojson t/*.json.gz
    """
    from app.trips.prefetch import TripPrefetch

    # The files are read and parsed by a reader process (one trip ahead) while this one
    # imports the estimation modules and then estimates (app.trips.prefetch); the console
    # script started it before the command line's imports where it could (app.entry).
    prefetch = TripPrefetch.adopt(trips) or TripPrefetch(trips, parse=True)
    from app.estimation.batch import run_batch
    from app.estimation.config import load_params
    from app.estimation.export import (
        feature_collection,
        individual_features,
        level_summary,
        segment_feature,
        track_feature,
    )

    overrides = list(param or [])
    if method:
        overrides.append(f"aggregation.method={method}")
    params = load_params(config, overrides)
    network = None
    if roads is not None:
        from app.roads import build_network, read_roads

        network = build_network(read_roads(roads))
    dem_obj = None
    if dem is not None:
        from app.elevation import open_dem

        dem_obj = open_dem(dem)
    rejected: list[str] = []
    with progress_bar("estimating", total=len(trips)) as step:

        def on_trip(name: str, res: object, reason: str | None) -> None:
            if reason:
                rejected.append(f"{name}: {reason}")
            step()

        result = run_batch(trips, network, dem_obj, params, on_trip=on_trip, prefetch=prefetch)
    for line in rejected:
        typer.echo(f"rejected {line}", err=True)
    processed = [r for r in result.trips if r.status == "processed"]
    if network is not None:
        feats = [
            segment_feature(network.segment(sid), est) for sid, est in result.estimates.items()
        ]
    else:
        feats = [
            track_feature(r.trip_id, r.track, params.aggregation.output_step_m, level_summary(r))
            for r in processed
            if r.track is not None
        ]
    fc = feature_collection(
        feats,
        trips_processed=len(processed),
        trips_rejected=len(rejected),
        method=params.aggregation.method,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(orjson.dumps(fc))
    if individual is not None:
        individual.mkdir(parents=True, exist_ok=True)
        for r in processed:
            if network is not None:
                feats_i = individual_features(r, network, params.aggregation.output_step_m)
            else:
                assert r.track is not None
                feats_i = [
                    track_feature(
                        r.trip_id, r.track, params.aggregation.output_step_m, level_summary(r)
                    )
                ]
            (individual / f"{_safe_name(r.trip_id)}.geojson").write_bytes(
                orjson.dumps(feature_collection(feats_i, trip_id=r.trip_id, **r.summary()))
            )
    typer.echo(
        f"{len(processed)} trips processed, {len(rejected)} rejected; "
        f"{len(feats)} {'segments' if network is not None else 'profiles'} written to {out}"
    )
    if not processed:
        raise typer.Exit(2)
