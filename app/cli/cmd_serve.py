"""`roadgrade serve`: run the HTTP API (embedded default: SQLite + in-process worker)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated

import typer

from app.cli import app, require_service


def configure_logging(level: str) -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


@app.command("serve")
def serve(
    host: Annotated[str, typer.Option(help="Interface to listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port.")] = 8000,
    data_dir: Annotated[
        Path | None,
        typer.Option(
            "--data-dir", help="Embedded database folder [default: ROADGRADE_DATA_DIR or ./var]."
        ),
    ] = None,
    migrate: Annotated[
        bool, typer.Option(help="Apply the database migrations first (always when embedded).")
    ] = True,
) -> None:
    """Run the API. Without ROADGRADE_DATABASE_URL / ROADGRADE_REDIS_URL it uses SQLite under
    the data dir and processes uploads on an in-process worker. Settings: docs/service.md.

    Example: ROADGRADE_OPERATOR_TOKENS=my-operator-token-0123 roadgrade serve --port 8000
    """
    require_service("serve")
    import uvicorn

    from app.api.main import create_app
    from app.settings import Settings
    from app.store import migrate as store_migrate

    settings = Settings.build() if data_dir is None else Settings.build(data_dir=data_dir)
    configure_logging(settings.api.log_level)
    if migrate or settings.store.is_embedded_database:
        store_migrate.upgrade(settings.store.resolved_database_url)
    log = logging.getLogger("app.cli")
    if settings.store.is_embedded_database:
        log.info("embedded database: %s", settings.store.resolved_database_url)
    if not settings.api.operator_tokens:
        log.warning("ROADGRADE_OPERATOR_TOKENS is empty: the admin endpoints refuse everyone")
    typer.echo(f"roadgrade API on http://{host}:{port}  (docs: http://{host}:{port}/docs)")
    uvicorn.run(create_app(settings), host=host, port=port, log_level="info", access_log=False)
