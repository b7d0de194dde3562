"""The segment estimates' summary (mean and steepest grade), stored at aggregation.

Maps (vector tiles, OGC API - Features) and lists show a segment's mean and steepest grade;
storing them with the estimate means those reads need no profile array.

Revision ID: 0004_segment_summary
Revises: 0003_hardening
Create Date: 2026-12-17
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from app.estimation.products import grade_summary
from app.store.codec import decode_f32

revision: str = "0004_segment_summary"
down_revision: str | None = "0003_hardening"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    # nullable, no default: an instant catalogue change on PostgreSQL, whatever the table size
    op.add_column("segment_estimates", sa.Column("mean_grade_deg", sa.Float(), nullable=True))
    op.add_column("segment_estimates", sa.Column("max_grade_deg", sa.Float(), nullable=True))
    # backfill from the stored profiles, a batch at a time
    conn = op.get_bind()
    table = sa.table(
        "segment_estimates",
        sa.column("segment_id", sa.String()),
        sa.column("grade_deg", sa.LargeBinary()),
        sa.column("mean_grade_deg", sa.Float()),
        sa.column("max_grade_deg", sa.Float()),
    )
    last = ""
    while True:
        rows = conn.execute(
            sa.select(table.c.segment_id, table.c.grade_deg)
            .where(table.c.segment_id > last)
            .order_by(table.c.segment_id)
            .limit(1000)
        ).all()
        if not rows:
            break
        for segment_id, blob in rows:
            mean, steepest = grade_summary(decode_f32(blob))
            conn.execute(
                sa.update(table)
                .where(table.c.segment_id == segment_id)
                .values(mean_grade_deg=mean, max_grade_deg=steepest)
            )
        last = rows[-1][0]


def downgrade() -> None:
    with op.batch_alter_table("segment_estimates") as batch:
        batch.drop_column("max_grade_deg")
        batch.drop_column("mean_grade_deg")
