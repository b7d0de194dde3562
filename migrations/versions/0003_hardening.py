"""Hardening: raw-trip retention marker, replay fingerprints.

Revision ID: 0003_hardening
Revises: 0002_push
Create Date: 2026-12-14
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from app.store.types import UTCDateTime

revision: str = "0003_hardening"
down_revision: str | None = "0002_push"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    # nullable, no default: an instant catalogue change on PostgreSQL, whatever the table size
    op.add_column("trips", sa.Column("raw_deleted_at", UTCDateTime(), nullable=True))
    op.create_index("ix_trips_raw_deleted_at_created_at", "trips", ["raw_deleted_at", "created_at"])
    op.create_table(
        "trip_fingerprints",
        sa.Column("trip_id", sa.String(128), nullable=False),
        sa.Column("rate_hz", sa.Float(), nullable=False),
        sa.Column("fingerprint", sa.LargeBinary(), nullable=False),
        sa.Column("created_at", UTCDateTime(), nullable=False),
        sa.ForeignKeyConstraint(
            ["trip_id"],
            ["trips.trip_id"],
            name="fk_trip_fingerprints_trip_id_trips",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("trip_id", name="pk_trip_fingerprints"),
    )


def downgrade() -> None:
    op.drop_table("trip_fingerprints")
    op.drop_index("ix_trips_raw_deleted_at_created_at", table_name="trips")
    # a plain ALTER TABLE ... DROP COLUMN (SQLite >= 3.35): batch mode would copy the table,
    # and dropping the copied original would cascade to every trip's results
    op.drop_column("trips", "raw_deleted_at")
