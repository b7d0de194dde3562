"""Run the Alembic migrations from code (serve, the operator CLI, tests)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config

import app

PROJECT_ROOT = Path(app.__file__).resolve().parents[1]
MIGRATIONS_DIR = PROJECT_ROOT / "migrations"

# Tables that PostGIS itself owns; autogenerate and model checks must leave them alone.
POSTGIS_TABLES = frozenset({"spatial_ref_sys"})
# Tables that exist on PostgreSQL only, derived from the mapped ones and kept by triggers
# (migration 0007: what the vector tiles draw); not mapped, so autogenerate leaves them alone.
POSTGRESQL_DERIVED_TABLES = frozenset({"map_lines"})
# Indexes that exist on PostgreSQL only (`Index.ddl_if(dialect="postgresql")` in the models).
POSTGRESQL_ONLY_INDEXES = frozenset({"ix_segments_geom"})


def include_object_for(dialect_name: str) -> Callable[..., bool]:
    """Alembic autogenerate filter for one dialect."""

    def include_object(
        obj: Any, name: str | None, type_: str, reflected: bool, compare_to: Any
    ) -> bool:
        if type_ == "table" and name in POSTGIS_TABLES | POSTGRESQL_DERIVED_TABLES:
            return False
        return not (
            type_ == "index" and dialect_name != "postgresql" and name in POSTGRESQL_ONLY_INDEXES
        )

    return include_object


def alembic_config(database_url: str) -> Config:
    cfg = Config(str(PROJECT_ROOT / "alembic.ini"))
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    # env.py reads this attribute before falling back to the settings.
    cfg.attributes["database_url"] = database_url
    return cfg


def upgrade(database_url: str, revision: str = "head") -> None:
    command.upgrade(alembic_config(database_url), revision)


def downgrade(database_url: str, revision: str) -> None:
    command.downgrade(alembic_config(database_url), revision)
