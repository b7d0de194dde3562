"""`roadgrade import ...`: phone-logger exports to ``roadgrade.trip/v1`` files.

`sensorlogger` reads Sensor Logger's zip, folder or JSON export; `auto` tells the logger from the
file (Sensor Logger, captured HTTP Push bodies, SensorLog, phyphox) and refuses a Torque Pro log
on its own (it has no gyroscope) while `--obd` merges a Torque log's OBD-II speed into a phone
recording of the same drive. Every converted trip is checked with the contract's validator
before it is written, so a file that the service would refuse is refused here, with the reason.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from app.cli import app
from app.cli.progress import progress_bar

importer = typer.Typer(
    help=(
        "Convert phone-logger exports to roadgrade.trip/v1 files.\n\n"
        "Example: roadgrade import sensorlogger Recording.zip --out trip.json.gz"
    ),
    no_args_is_help=True,
)
app.add_typer(importer, name="import")

OutOption = Annotated[
    Path | None,
    typer.Option(
        "--out", help="Trip file to write (.json or .json.gz) [default: <trip_id>.json.gz]."
    ),
]
DeviceOption = Annotated[
    str | None,
    typer.Option(
        "--device-id",
        help="Pseudonymous id of the phone (default: from the export, else from its content).",
    ),
]
TripOption = Annotated[
    str | None, typer.Option("--trip-id", help="Trip id (default: derived from the content).")
]
ObdOption = Annotated[
    Path | None,
    typer.Option(
        "--obd",
        exists=True,
        dir_okay=False,
        help="A Torque Pro trackLog.csv of the same drive: its OBD-II speed is merged in.",
    ),
]
TORQUE_HINT = "; to use its speed: roadgrade import auto PHONE_EXPORT --obd {path}"


def _summary(doc: dict[str, Any]) -> list[str]:
    lines = []
    for name, stream in doc["streams"].items():
        t = stream["t"]
        n = len(t)
        span = float(t[-1] - t[0]) if n > 1 else 0.0
        rate = (n - 1) / span if span > 0 else 0.0
        lines.append(f"  {name:14s} {n:8d} samples  {span:8.1f} s  {rate:7.1f} Hz")
    return lines


def _finish(result: Any, steps: Any, out: Path | None, obd: Path | None) -> None:
    """Merge OBD speed, validate, write, report (steps ticks the progress bar)."""
    import orjson

    from app.importers import merge_obd_speed, obd_speed_from_torque
    from app.trips import TripError, parse_trip, trip_to_bytes, write_trip

    doc = result.trip
    notes = list(result.notes)
    if obd is not None:
        t_s, speed_mps = obd_speed_from_torque(obd, utc_offset_s=result.utc_offset_s)
        doc = merge_obd_speed(doc, t_s, speed_mps)
        notes.append(f"obd_speed: {len(doc['streams']['obd_speed']['t'])} samples from {obd.name}")
    steps(description="validating")
    try:
        trip = parse_trip(orjson.loads(trip_to_bytes(doc)))
    except TripError as exc:
        raise ValueError(
            f"the converted trip would be refused by the service: {exc.field}: {exc.message}"
        ) from None
    notes += list(trip.notes)
    steps(description="writing")
    path = out if out is not None else Path(f"{doc['trip_id']}.json.gz")
    write_trip(doc, path)
    steps(description="done")
    typer.echo(f"{result.source_format} -> {path}")
    typer.echo(f"  trip_id {doc['trip_id']}, device_id {doc['device_id']}")
    for line in _summary(doc):
        typer.echo(line)
    for note in notes:
        typer.echo(f"note: {note}")


@importer.command("sensorlogger")
def sensorlogger_cmd(
    source: Annotated[
        Path,
        typer.Argument(
            exists=True, help="The zip export, its extracted folder, or the JSON export."
        ),
    ],
    out: OutOption = None,
    device_id: DeviceOption = None,
    trip_id: TripOption = None,
    platform: Annotated[
        str | None,
        typer.Option(help="ios or android, when the export has no Metadata.csv to say so."),
    ] = None,
    obd: ObdOption = None,
) -> None:
    """Convert a Sensor Logger export (Android or iOS) to a trip file.

    Columns are read by name; iOS signs and units are converted to the contract's (Android)
    convention; stale and pre-start samples are dropped and listed as notes.

    Example: roadgrade import sensorlogger SensorLogger-2025-04-28_22-04-35.zip --out trip.json.gz
    """
    from app.importers import import_sensorlogger

    with progress_bar("reading the export", total=4) as step:
        result = import_sensorlogger(
            source, trip_id=trip_id, device_id=device_id, platform=platform
        )
        step(description="converted")
        _finish(result, step, out, obd)


@importer.command("auto")
def auto_cmd(
    source: Annotated[
        Path,
        typer.Argument(
            exists=True,
            help="An export of Sensor Logger (zip, folder, JSON, captured push bodies), "
            "SensorLog (CSV or zip) or phyphox (CSV or zip).",
        ),
    ],
    out: OutOption = None,
    device_id: DeviceOption = None,
    trip_id: TripOption = None,
    obd: ObdOption = None,
) -> None:
    """Tell the logger from the file and convert it to a trip file.

    A Torque Pro trackLog.csv alone is refused (no gyroscope): pass it with --obd next to the
    phone's own recording of the drive.

    Example: roadgrade import auto dataset1_phone.csv --obd trackLog.csv --out trip.json.gz
    """
    from app.importers import LoggerFormatError, detect_format, import_file

    with progress_bar("detecting the format", total=4) as step:
        fmt = detect_format(source)
        step(description=f"reading {fmt}")
        try:
            result = import_file(source, trip_id=trip_id, device_id=device_id)
        except LoggerFormatError as exc:
            if fmt == "torque-csv":
                raise LoggerFormatError(f"{exc}{TORQUE_HINT.format(path=source)}") from None
            raise
        _finish(result, step, out, obd)
