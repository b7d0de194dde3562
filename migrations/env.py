"""Alembic environment: the URL comes from the caller or from the service's settings."""

from __future__ import annotations

from logging.config import fileConfig

from alembic import context

from app.store.db import make_engine
from app.store.migrate import include_object_for
from app.store.models import Base

config = context.config
if config.config_file_name is not None and not config.attributes.get("database_url"):
    # Only the `alembic` command line configures logging; code that runs the migrations
    # (serve, tests) keeps its own logging setup.
    fileConfig(config.config_file_name, disable_existing_loggers=False)

target_metadata = Base.metadata


def _database_url() -> str:
    url = config.attributes.get("database_url")
    if url:
        return str(url)
    from app.settings import Settings  # the entry point builds the settings, not the import

    return Settings().store.resolved_database_url


def run_migrations_offline() -> None:
    url = _database_url()
    context.configure(
        url=url,
        target_metadata=target_metadata,
        literal_binds=True,
        render_as_batch=url.startswith("sqlite"),
        include_object=include_object_for("sqlite" if url.startswith("sqlite") else "postgresql"),
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    engine = make_engine(_database_url())
    try:
        with engine.connect() as connection:
            context.configure(
                connection=connection,
                target_metadata=target_metadata,
                render_as_batch=connection.dialect.name == "sqlite",
                include_object=include_object_for(connection.dialect.name),
            )
            with context.begin_transaction():
                context.run_migrations()
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
