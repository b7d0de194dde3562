"""`roadgrade demo`: a simulated world served on the embedded default, its fleet uploaded over HTTP.

Everything goes through the public API, as phones and operators would use it: the road network
import, one device registration per simulated phone, the trip uploads, the aggregation job and
the segment reads that the accuracy table is computed from.
"""

from __future__ import annotations

import secrets
import threading
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from app.cli import app, require_service

DEMO_SCENARIO = "demo"


def _start_server(settings: Any, host: str, port: int) -> tuple[Any, threading.Thread]:
    import uvicorn

    from app.api.main import create_app

    config = uvicorn.Config(
        create_app(settings), host=host, port=port, log_level="warning", access_log=False
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name="roadgrade-demo-api", daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError(f"the API did not start on {host}:{port} (port in use?)")
        time.sleep(0.05)
    return server, thread


def _world(scenario: str, seed: int, world_dir: Path, console: Any) -> Path:
    """Simulate the world once; a later demo with the same scenario and seed reuses it."""
    from app.simulation import simulate

    marker = world_dir / f".simulated-{scenario}-{seed}"
    if marker.exists():
        console.print(f"world: reusing {world_dir}")
        return world_dir
    with console.status(f"simulating the '{scenario}' world (seed {seed})...") as status:
        simulate(
            scenario, seed, world_dir, progress=lambda msg: status.update(f"simulating: {msg}")
        )
    marker.touch()
    return world_dir


def _fresh_database(data_dir: Path) -> None:
    for suffix in ("", "-wal", "-shm"):
        (data_dir / f"roadgrade.db{suffix}").unlink(missing_ok=True)


def _bbox(roads: dict[str, Any]) -> tuple[float, float, float, float]:
    import numpy as np

    coords = np.concatenate(
        [np.asarray(f["geometry"]["coordinates"], float).reshape(-1, 2) for f in roads["features"]]
    )
    lo = coords.min(axis=0) - 0.001
    hi = coords.max(axis=0) + 0.001
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


@app.command("demo")
def demo(
    host: Annotated[str, typer.Option(help="Interface to serve on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port.")] = 8000,
    data_dir: Annotated[Path, typer.Option("--data-dir", help="World and database.")] = Path(
        "var/demo"
    ),
    scenario: Annotated[str, typer.Option(help="Simulator scenario.")] = DEMO_SCENARIO,
    seed: Annotated[int, typer.Option(help="Simulator seed.")] = 1,
    exit_after: Annotated[
        bool, typer.Option("--exit", help="Stop after the accuracy table instead of serving.")
    ] = False,
) -> None:
    """Simulate a world, serve it (SQLite + in-process worker), upload its fleet over HTTP,
    wait for processing and aggregation, print the accuracy against the truth, keep serving.

    Example: roadgrade demo --port 8000   (or --exit to stop after the accuracy table)
    """
    require_service("demo")
    import gzip

    import httpx
    import numpy as np
    import orjson
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table

    from app.cli.cmd_serve import configure_logging
    from app.evaluation.metrics import ErrorSample
    from app.settings import Settings
    from app.simulation import load_truth
    from app.store import migrate

    console = Console()
    configure_logging("WARNING")
    data_dir.mkdir(parents=True, exist_ok=True)
    world_dir = _world(scenario, seed, data_dir / f"world-{scenario}-{seed}", console)
    roads_bytes = (world_dir / "roads.geojson").read_bytes()
    roads = orjson.loads(roads_bytes)
    truth = load_truth(world_dir / "truth.json")
    trip_paths = sorted((world_dir / "trips").glob("*.json.gz"))
    phones = {p: orjson.loads(gzip.decompress(p.read_bytes()))["device_id"] for p in trip_paths}

    operator_token = secrets.token_urlsafe(24)
    n_phones = len(set(phones.values()))
    settings = Settings.build(
        data_dir=data_dir,
        database_url=None,
        redis_url=None,
        worker="inprocess",
        dem=world_dir / "dem.tif",
        operator_tokens=[operator_token],
        # k-anonymity as in production, but never above the number of simulated phones
        min_devices=min(3, n_phones),
        aggregation_interval_s=2.0,
        sweep_interval_s=10.0,
    )
    _fresh_database(data_dir)
    migrate.upgrade(settings.store.resolved_database_url)
    server, thread = _start_server(settings, host, port)
    base = f"http://{host}:{port}"
    console.print(f"API on [bold]{base}[/bold] (SQLite at {settings.store.resolved_database_url})")

    op = httpx.Client(
        base_url=base, headers={"Authorization": f"Bearer {operator_token}"}, timeout=120
    )
    r = op.post(
        "/v1/admin/roads", content=roads_bytes, headers={"Content-Type": "application/geo+json"}
    )
    r.raise_for_status()
    console.print(f"road network: {r.json()['n_segments']} segments")
    tokens: dict[str, str] = {}
    for phone in sorted(set(phones.values())):
        resp = op.post("/v1/admin/devices", json={"label": phone})
        resp.raise_for_status()
        tokens[phone] = resp.json()["token"]
    console.print(f"devices: {len(tokens)} registered")

    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    t0 = time.monotonic()
    n_bytes = 0
    with Progress(*columns, console=console) as progress:
        up = progress.add_task("uploading trips", total=len(trip_paths))
        for path in trip_paths:
            payload = path.read_bytes()
            n_bytes += len(payload)
            resp = httpx.post(
                f"{base}/v1/trips",
                content=payload,
                timeout=120,
                headers={
                    "Authorization": f"Bearer {tokens[phones[path]]}",
                    "Content-Type": "application/json",
                    "Content-Encoding": "gzip",
                },
            )
            if resp.status_code != 202:
                raise RuntimeError(
                    f"upload of {path.name} answered {resp.status_code}: {resp.text}"
                )
            progress.advance(up)
        upload_s = time.monotonic() - t0
        proc = progress.add_task("processing trips", total=len(trip_paths))
        while True:
            counts = op.get("/v1/admin/stats").json()["trips"]
            finished = counts["processed"] + counts["rejected"]
            progress.update(proc, completed=finished)
            if finished >= len(trip_paths):
                break
            time.sleep(0.5)
        job = op.post("/v1/admin/aggregations").json()
        agg = progress.add_task("aggregating segments (CRH)", total=max(job["n_segments"], 1))
        while True:
            state = op.get(f"/v1/admin/aggregations/{job['job_id']}").json()
            progress.update(agg, completed=state["n_done"])
            if state["status"] in ("succeeded", "failed"):
                break
            time.sleep(0.3)
    if state["status"] != "succeeded":
        raise RuntimeError(f"aggregation job failed: {state['error']}")
    console.print(
        f"uploaded {len(trip_paths)} trips ({n_bytes / 1e6:.1f} MB) in {upload_s:.1f} s; "
        f"processed {counts['processed']}, rejected {counts['rejected']}"
    )

    minlon, minlat, maxlon, maxlat = _bbox(roads)
    bbox = f"{minlon:.5f},{minlat:.5f},{maxlon:.5f},{maxlat:.5f}"
    table = Table(title=f"Published grade profiles vs the simulator's truth ('{scenario}')")
    for col in ("segment", "length m", "trips", "devices", "coverage", "AE50 deg", "AE90 deg"):
        table.add_column(col, justify="left" if col == "segment" else "right")
    total = ErrorSample()
    cursor = None
    while True:
        params: dict[str, Any] = {"bbox": bbox, "limit": 1000}
        if cursor:
            params["cursor"] = cursor
        page = httpx.get(f"{base}/v1/segments", params=params, timeout=60).json()
        for feat in page["features"]:
            seg = httpx.get(f"{base}/v1/segments/{feat['id']}", timeout=60).json()
            props = seg["properties"]
            prof = props["profile"]
            grade = np.array([np.nan if v is None else v for v in prof["grade_deg"]])
            dist = np.arange(grade.size) * prof["step_m"]
            true = truth.segment_grade(
                props["road_id"], np.asarray(seg["geometry"]["coordinates"]), dist
            )
            one = ErrorSample()
            one.add(grade, true, prof["step_m"])
            total.merge(one)
            s = one.summary()
            table.add_row(
                feat["id"],
                f"{props['length_m']:.0f}",
                str(props["n_trips"]),
                str(props["n_devices"]),
                f"{props['coverage']:.0%}",
                "-" if s["ae50_deg"] is None else f"{s['ae50_deg']:.2f}",
                "-" if s["ae90_deg"] is None else f"{s['ae90_deg']:.2f}",
            )
        cursor = page["next_cursor"]
        if not cursor:
            break
    s = total.summary()
    if s["ae50_deg"] is not None:
        table.add_section()
        table.add_row(
            "all",
            f"{s['evaluated_m']:.0f}",
            "",
            "",
            "",
            f"{s['ae50_deg']:.2f}",
            f"{s['ae90_deg']:.2f}",
        )
    console.print(table)
    lon_c, lat_c = (minlon + maxlon) / 2, (minlat + maxlat) / 2
    console.print(
        f"\nOpen [bold]{base}/docs[/bold] for the API.\n"
        f"  segments:  {base}/v1/segments?bbox={bbox}&profile=true\n"
        f"  a grade:   {base}/v1/grade?lat={lat_c:.5f}&lon={lon_c:.5f}&bearing=0\n"
        f"  operator token for /v1/admin: {operator_token}"
    )
    if exit_after:
        server.should_exit = True
        thread.join(30)
        return
    console.print("Serving; Ctrl-C to stop.")
    try:
        while thread.is_alive():
            thread.join(1.0)
    except KeyboardInterrupt:
        server.should_exit = True
        thread.join(30)
