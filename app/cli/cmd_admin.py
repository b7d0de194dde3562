"""`roadgrade admin ...`: operator commands that talk to the database directly."""

from __future__ import annotations

from typing import Annotated

import typer

from app.cli import app, require_service

admin = typer.Typer(
    help=(
        "Operator commands (database migrations, devices, reprocessing).\n\n"
        'Example: roadgrade admin create-device "Ana\'s phone"'
    ),
    no_args_is_help=True,
)
app.add_typer(admin, name="admin")


@admin.callback()
def _needs_service() -> None:
    require_service("admin")


@admin.command("migrate")
def migrate_cmd(
    revision: Annotated[str, typer.Argument(help="Alembic revision.")] = "head",
) -> None:
    """Apply the database migrations (run this before starting the API in production).

    Example: ROADGRADE_DATABASE_URL=postgresql+psycopg://db/roadgrade roadgrade admin migrate
    """
    from app.settings import Settings
    from app.store import migrate

    settings = Settings()
    migrate.upgrade(settings.store.resolved_database_url, revision)
    typer.echo(f"database at revision {revision}")


@admin.command("create-device")
def create_device_cmd(label: Annotated[str, typer.Argument(help="A name for the device.")]) -> None:
    """Register a device and print its token (shown only once).

    Example: roadgrade admin create-device "Ana's phone"
    """
    from app.settings import Settings
    from app.store import Database, utcnow
    from app.store import devices as store_devices

    settings = Settings()
    db = Database(settings.store.resolved_database_url)
    try:
        with db.unit_of_work() as session:
            device, token = store_devices.create_device(session, label, utcnow())
            device_id = device.device_id
    finally:
        db.dispose()
    typer.echo(f"device_id: {device_id}\ntoken:     {token}")


@admin.command("reprocess")
def reprocess_cmd(
    trip_ids: Annotated[list[str] | None, typer.Argument(help="Trips to reprocess.")] = None,
    all_trips: Annotated[
        bool, typer.Option("--all", help="Every trip (after an upgrade).")
    ] = False,
) -> None:
    """Queue trips for processing again (needs the Celery broker, ROADGRADE_REDIS_URL).

    Example: ROADGRADE_REDIS_URL=redis://localhost:6379/0 roadgrade admin reprocess --all
    """
    from app.processing.context import ProcessingContext
    from app.processing.queue import CeleryTaskQueue
    from app.processing.trip_manager import TripManager
    from app.settings import Settings

    settings = Settings()
    if not settings.worker.redis_url:
        raise typer.BadParameter(
            "ROADGRADE_REDIS_URL is not set; on the embedded default use "
            "POST /v1/admin/trips/{id}/reprocess"
        )
    ctx = ProcessingContext.from_settings(settings)
    queue = CeleryTaskQueue.from_settings(settings.worker)
    try:
        done = TripManager(ctx).reprocess(queue, trip_ids or [], all_trips=all_trips)
    finally:
        queue.stop()
        ctx.close()
    typer.echo(f"{len(done.queued)} trips queued")
    if done.processing:
        typer.echo(f"{len(done.processing)} trips being processed now, left to their run")
    if done.missing:
        typer.echo(f"no such trips: {', '.join(done.missing)}", err=True)
