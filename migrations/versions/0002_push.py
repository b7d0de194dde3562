"""Sensor Logger HTTP Push: sessions and their durably stored batches.

Revision ID: 0002_push
Revises: 0001
Create Date: 2026-12-13
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from app.store.models import BigId
from app.store.types import UTCDateTime

revision: str = "0002_push"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "push_sessions",
        sa.Column("id", BigId, autoincrement=True, nullable=False),
        sa.Column("device_id", sa.String(64), nullable=False),
        sa.Column("session_id", sa.String(128), nullable=False),
        sa.Column("part", sa.Integer(), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("reported_device_id", sa.String(128), nullable=True),
        sa.Column("n_messages", sa.Integer(), nullable=False),
        sa.Column("n_bytes", sa.BigInteger(), nullable=False),
        sa.Column("sensors", sa.JSON(), nullable=False),
        sa.Column("notice", sa.Text(), nullable=True),
        sa.Column("close_reason", sa.String(32), nullable=True),
        sa.Column("trip_id", sa.String(128), nullable=True),
        sa.Column("first_seen_at", UTCDateTime(), nullable=False),
        sa.Column("last_seen_at", UTCDateTime(), nullable=False),
        sa.Column("due_at", UTCDateTime(), nullable=False),
        sa.Column("closed_at", UTCDateTime(), nullable=True),
        sa.ForeignKeyConstraint(
            ["device_id"], ["devices.device_id"], name="fk_push_sessions_device_id_devices"
        ),
        sa.PrimaryKeyConstraint("id", name="pk_push_sessions"),
        sa.UniqueConstraint(
            "device_id", "session_id", "part", name="uq_push_sessions_device_id_session_id_part"
        ),
    )
    op.create_index("ix_push_sessions_status_due_at", "push_sessions", ["status", "due_at"])
    op.create_index("ix_push_sessions_device_id_status", "push_sessions", ["device_id", "status"])

    op.create_table(
        "push_messages",
        sa.Column("id", BigId, autoincrement=True, nullable=False),
        sa.Column("device_id", sa.String(64), nullable=False),
        sa.Column("session_id", sa.String(128), nullable=False),
        sa.Column("message_id", sa.BigInteger(), nullable=False),
        sa.Column("part", sa.Integer(), nullable=False),
        sa.Column("body_gzip", sa.LargeBinary(), nullable=True),
        sa.Column("body_sha256", sa.String(64), nullable=False),
        sa.Column("n_bytes", sa.Integer(), nullable=False),
        sa.Column("received_at", UTCDateTime(), nullable=False),
        sa.ForeignKeyConstraint(
            ["device_id"], ["devices.device_id"], name="fk_push_messages_device_id_devices"
        ),
        sa.PrimaryKeyConstraint("id", name="pk_push_messages"),
        sa.UniqueConstraint(
            "device_id",
            "session_id",
            "message_id",
            name="uq_push_messages_device_id_session_id_message_id",
        ),
    )
    op.create_index(
        "ix_push_messages_device_id_session_id_part",
        "push_messages",
        ["device_id", "session_id", "part"],
    )


def downgrade() -> None:
    op.drop_table("push_messages")
    op.drop_table("push_sessions")
