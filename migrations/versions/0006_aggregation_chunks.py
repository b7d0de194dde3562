"""Aggregation jobs fanned out: the chunks of a job, each a task of its own.

Revision ID: 0006_aggregation_chunks
Revises: 0005_segment_features
Create Date: 2026-12-17
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from app.store.types import UTCDateTime

revision: str = "0006_aggregation_chunks"
down_revision: str | None = "0005_segment_features"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "aggregation_chunks",
        sa.Column("job_id", sa.String(32), nullable=False),
        sa.Column("chunk_index", sa.Integer(), nullable=False),
        sa.Column("segment_ids", sa.JSON(), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("n_done", sa.Integer(), nullable=False),
        sa.Column("n_updated", sa.Integer(), nullable=False),
        sa.Column("updated_at", UTCDateTime(), nullable=False),
        sa.ForeignKeyConstraint(
            ["job_id"],
            ["aggregation_jobs.job_id"],
            name="fk_aggregation_chunks_job_id_aggregation_jobs",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("job_id", "chunk_index", name="pk_aggregation_chunks"),
    )


def downgrade() -> None:
    op.drop_table("aggregation_chunks")
