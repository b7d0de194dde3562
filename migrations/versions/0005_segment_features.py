"""The published features' cache: each estimate's GeoJSON Feature serialised at aggregation.

Reads of `/v1/segments` send these bytes (with and without the profile) instead of decoding
the profile arrays and serialising them on every request; being in the database, every API
process shares them. Existing estimates are backfilled here.

Revision ID: 0005_segment_features
Revises: 0004_segment_summary
Create Date: 2026-12-17
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.orm import Session

from app.store import features
from app.store.types import UTCDateTime

revision: str = "0005_segment_features"
down_revision: str | None = "0004_segment_summary"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "segment_features",
        sa.Column("segment_id", sa.String(128), nullable=False),
        sa.Column("input_digest", sa.String(64), nullable=False),
        sa.Column("feature_json", sa.LargeBinary(), nullable=False),
        sa.Column("etag", sa.String(64), nullable=False),
        sa.Column("profile_feature_json", sa.LargeBinary(), nullable=False),
        sa.Column("profile_etag", sa.String(64), nullable=False),
        sa.Column("built_at", UTCDateTime(), nullable=False),
        sa.ForeignKeyConstraint(
            ["segment_id"],
            ["segment_estimates.segment_id"],
            name="fk_segment_features_segment_id_segment_estimates",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("segment_id", name="pk_segment_features"),
    )
    # backfill from the stored estimates, a batch at a time
    session = Session(bind=op.get_bind())
    last = ""
    while True:
        ids = list(
            session.scalars(
                sa.select(sa.column("segment_id"))
                .select_from(sa.table("segment_estimates"))
                .where(sa.column("segment_id") > last)
                .order_by(sa.column("segment_id"))
                .limit(500)
            )
        )
        if not ids:
            break
        features.refresh(session, ids)
        last = ids[-1]
    session.flush()


def downgrade() -> None:
    op.drop_table("segment_features")
