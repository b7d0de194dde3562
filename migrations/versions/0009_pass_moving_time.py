"""Passes keep their moving time: `passes.moving_time_s`, a float32 blob per profile bin.

The drift of a pass's gyro profile is linear in moving time between Eq. 7's knots (the clock
stands still at the stops, where the gyro rate is zeroed), for Indiv-Prof and for Agg-Anch-Prof
alike (app.estimation.passes.drift_corrected_pass). Rows stored before have none (NULL): their
drift stays linear in distance, the paper's lines, until the trip is reprocessed.

Revision ID: 0009_pass_moving_time
Revises: 0008_published_notify
Create Date: 2026-12-18
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0009_pass_moving_time"
down_revision: str | None = "0008_published_notify"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("passes", sa.Column("moving_time_s", sa.LargeBinary(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("passes") as batch:
        batch.drop_column("moving_time_s")
