"""Shared pieces of the load and scale benchmarks: a throw-away PostGIS database, the API as a
uvicorn process of its own, devices, and the `wrk` load generator with its latency figures.

The benchmarks are bounded in time (`wrk -d`) and in count (the Lua scripts stop after
`max_requests`); every figure is printed and written as JSON under out/load/.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import sqlalchemy as sa

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from app.store import migrate  # noqa: E402

OUT = ROOT / "out" / "load"
OPERATOR = "bench-operator-token-0123456789"
PG_DEFAULT = os.environ.get(
    "ROADGRADE_TEST_DATABASE_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)
REDIS_DEFAULT = os.environ.get("ROADGRADE_TEST_REDIS_URL", "redis://127.0.0.1:6379/14")


def wrk_arguments(
    doc: str | None,
    *,
    duration_s: int,
    connections: int,
    grid: int | None = None,
    api_workers: int | None = None,
) -> argparse.ArgumentParser:
    """The command line of a wrk benchmark, with its docstring as help: --grid (the seeded
    grid's size, when given), --duration-s and --connections (wrk's), --api-workers (when
    given); the benchmark adds its own options after these."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawTextHelpFormatter)
    if grid is not None:
        ap.add_argument("--grid", type=int, default=grid)
    ap.add_argument("--duration-s", type=int, default=duration_s)
    ap.add_argument("--connections", type=int, default=connections)
    if api_workers is not None:
        ap.add_argument("--api-workers", type=int, default=api_workers)
    return ap


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def postgis_database(name: str, base_url: str = PG_DEFAULT, keep: bool = False) -> Iterator[str]:
    """A fresh, migrated database on the PostGIS server; dropped at the end.

    `keep`: the database is named after `name` alone, kept at the end and used again (migrated
    to the head) by the next run with the same name: the caller checks what it holds."""
    admin = sa.create_engine(base_url, isolation_level="AUTOCOMMIT")
    db = f"roadgrade_load_{name}" if keep else f"roadgrade_load_{name}_{os.getpid()}"
    with admin.connect() as conn:
        exists = conn.execute(sa.text("SELECT 1 FROM pg_database WHERE datname = :d"), {"d": db})
        if not keep or exists.first() is None:
            conn.execute(sa.text(f'DROP DATABASE IF EXISTS "{db}" WITH (FORCE)'))
            conn.execute(sa.text(f'CREATE DATABASE "{db}"'))
    url = sa.make_url(base_url).set(database=db).render_as_string(hide_password=False)
    try:
        migrate.upgrade(url)
        yield url
    finally:
        if not keep:
            with admin.connect() as conn:
                conn.execute(sa.text(f'DROP DATABASE IF EXISTS "{db}" WITH (FORCE)'))
        admin.dispose()


@contextmanager
def api_process(
    env: dict[str, str],
    workers: int = 1,
    log: Path | None = None,
    factory: str = "app.api.main:create_app",
    root: Path = ROOT,
) -> Iterator[str]:
    """`uvicorn --factory FACTORY` (the API by default; bench/load's modules are importable
    too) as its own process group (the load generator then does not share the API's
    interpreter); yields the base URL. `root`: the source tree the app is imported from (another
    checkout of the project, for a baseline measured in the same run)."""
    port = free_port()
    full = {k: v for k, v in os.environ.items() if not k.startswith("ROADGRADE_")}
    pythonpath = os.pathsep.join((str(root), str(Path(__file__).resolve().parent)))
    full.update(ROADGRADE_OPERATOR_TOKENS=OPERATOR, PYTHONPATH=pythonpath, **env)
    out = (log or OUT / "api.log").open("wb")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "uvicorn",
            "--factory",
            factory,
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--workers",
            str(workers),
            "--log-level",
            "warning",
            "--no-access-log",
        ],
        cwd=root,
        env=full,
        stdout=out,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while True:
        try:
            if httpx.get(f"{base}/healthz", timeout=1).status_code in (200, 404):
                break
        except httpx.TransportError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError("the API did not start; see its log")
        time.sleep(0.2)
    try:
        yield base
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)


def operator(base: str) -> httpx.Client:
    return httpx.Client(base_url=base, headers={"Authorization": f"Bearer {OPERATOR}"}, timeout=120)


def new_devices(base: str, n: int) -> list[str]:
    with operator(base) as op:
        return [
            op.post("/v1/admin/devices", json={"label": f"load-{i}"}).json()["token"]
            for i in range(n)
        ]


_LATENCY = re.compile(r"^\s+(50|75|90|99)%\s+([\d.]+)(us|ms|s)\s*$", re.M)
_UNIT = {"us": 1e-3, "ms": 1.0, "s": 1000.0}


def run_wrk(
    url: str,
    script: Path,
    *,
    duration_s: int,
    connections: int,
    threads: int = 1,
    timeout_s: int = 60,
    env: dict[str, str] | None = None,
) -> dict[str, Any]:
    """Run wrk with a Lua script and --latency; returns its figures (ms) and its report (the
    script's `done()` prints one JSON line starting with RESULT)."""
    wrk = shutil.which("wrk")
    if wrk is None:
        raise SystemExit("wrk is not installed: apt-get install wrk")
    cmd = [
        wrk,
        f"-t{threads}",
        f"-c{connections}",
        f"-d{duration_s}s",
        f"--timeout={timeout_s}s",
        "--latency",
        "-s",
        str(script),
        url,
    ]
    run = subprocess.run(
        cmd, capture_output=True, text=True, env={**os.environ, **(env or {})}, check=True
    )
    text = run.stdout
    figures: dict[str, Any] = {"wrk": " ".join([*cmd[:-3], script.name, url])}
    for pct, value, unit in _LATENCY.findall(text):
        figures[f"p{pct}_ms"] = round(float(value) * _UNIT[unit], 2)
    m = re.search(r"Requests/sec:\s+([\d.]+)", text)
    figures["requests_per_s"] = float(m.group(1)) if m else None
    m = re.search(r"(\d+) requests in ([\d.]+)(m|s)", text)
    if m:
        figures["requests"] = int(m.group(1))
        figures["seconds"] = float(m.group(2)) * (60.0 if m.group(3) == "m" else 1.0)
    m = re.search(r"Socket errors: connect (\d+), read (\d+), write (\d+), timeout (\d+)", text)
    figures["socket_errors"] = sum(int(x) for x in m.groups()) if m else 0
    m = re.search(r"Non-2xx or 3xx responses: (\d+)", text)
    figures["non_2xx"] = int(m.group(1)) if m else 0
    for line in text.splitlines():
        if line.startswith("RESULT "):
            figures["script"] = json.loads(line[len("RESULT ") :])
    figures["raw"] = text
    return figures


def write_result(name: str, result: dict[str, Any]) -> Path:
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"{name}.json"
    clean = {k: v for k, v in result.items() if k != "raw"}
    path.write_text(json.dumps(clean, indent=2, default=str))
    return path
