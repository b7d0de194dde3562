"""Initial schema: devices, trips, results, passes, road network, estimates, jobs.

Revision ID: 0001
Revises:
Create Date: 2026-12-13
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from app.store.models import BigId
from app.store.types import LineStringType, UTCDateTime

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    postgres = op.get_bind().dialect.name == "postgresql"
    if postgres:
        op.execute("CREATE EXTENSION IF NOT EXISTS postgis")

    op.create_table(
        "devices",
        sa.Column("device_id", sa.String(64), nullable=False),
        sa.Column("label", sa.String(200), nullable=False),
        sa.Column("token_hash", sa.String(64), nullable=False),
        sa.Column("created_at", UTCDateTime(), nullable=False),
        sa.Column("revoked_at", UTCDateTime(), nullable=True),
        sa.PrimaryKeyConstraint("device_id", name="pk_devices"),
        sa.UniqueConstraint("token_hash", name="uq_devices_token_hash"),
    )

    op.create_table(
        "trips",
        sa.Column("trip_id", sa.String(128), nullable=False),
        sa.Column("device_id", sa.String(64), nullable=False),
        sa.Column("reported_device_id", sa.String(128), nullable=False),
        sa.Column("vehicle_id", sa.String(128), nullable=True),
        sa.Column("content_type", sa.String(100), nullable=False),
        sa.Column("raw_gzip", sa.LargeBinary(), nullable=False),
        sa.Column("raw_sha256", sa.String(64), nullable=False),
        sa.Column("raw_size_bytes", sa.BigInteger(), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("reason", sa.Text(), nullable=True),
        sa.Column("summary", sa.JSON(), nullable=True),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("lease_token", sa.String(32), nullable=True),
        sa.Column("lease_until", UTCDateTime(), nullable=True),
        sa.Column("algorithm_version", sa.String(32), nullable=True),
        sa.Column("created_at", UTCDateTime(), nullable=False),
        sa.Column("updated_at", UTCDateTime(), nullable=False),
        sa.Column("processed_at", UTCDateTime(), nullable=True),
        sa.ForeignKeyConstraint(
            ["device_id"], ["devices.device_id"], name="fk_trips_device_id_devices"
        ),
        sa.PrimaryKeyConstraint("trip_id", name="pk_trips"),
    )
    op.create_index("ix_trips_device_id", "trips", ["device_id"])
    op.create_index("ix_trips_status_updated_at", "trips", ["status", "updated_at"])

    op.create_table(
        "trip_results",
        sa.Column("trip_id", sa.String(128), nullable=False),
        sa.Column("algorithm_version", sa.String(32), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("reason", sa.Text(), nullable=True),
        sa.Column("source_id", sa.String(300), nullable=False),
        sa.Column("offset_deg", sa.Float(), nullable=False),
        sa.Column("offset_method", sa.String(32), nullable=False),
        sa.Column("n_passes", sa.Integer(), nullable=False),
        sa.Column("summary", sa.JSON(), nullable=False),
        sa.Column("processed_at", UTCDateTime(), nullable=False),
        sa.ForeignKeyConstraint(
            ["trip_id"],
            ["trips.trip_id"],
            name="fk_trip_results_trip_id_trips",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("trip_id", "algorithm_version", name="pk_trip_results"),
    )

    op.create_table(
        "passes",
        sa.Column("id", BigId, autoincrement=True, nullable=False),
        sa.Column("trip_id", sa.String(128), nullable=False),
        sa.Column("algorithm_version", sa.String(32), nullable=False),
        sa.Column("pass_index", sa.Integer(), nullable=False),
        sa.Column("segment_id", sa.String(128), nullable=False),
        sa.Column("source_id", sa.String(300), nullable=False),
        sa.Column("direction", sa.Integer(), nullable=False),
        sa.Column("profile_i0", sa.Integer(), nullable=False),
        sa.Column("profile_step_m", sa.Float(), nullable=False),
        sa.Column("anchor_i0", sa.Integer(), nullable=False),
        sa.Column("anchor_step_m", sa.Float(), nullable=False),
        sa.Column("t_start_s", sa.Float(), nullable=False),
        sa.Column("t_end_s", sa.Float(), nullable=False),
        sa.Column("offset_deg", sa.Float(), nullable=False),
        sa.Column("gyro_deg", sa.LargeBinary(), nullable=False),
        sa.Column("time_s", sa.LargeBinary(), nullable=False),
        sa.Column("indiv_deg", sa.LargeBinary(), nullable=False),
        sa.Column("anchor_deg", sa.LargeBinary(), nullable=False),
        sa.Column("dem_grade_deg", sa.LargeBinary(), nullable=False),
        sa.Column("similarity", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(
            ["trip_id"], ["trips.trip_id"], name="fk_passes_trip_id_trips", ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name="pk_passes"),
        sa.UniqueConstraint(
            "trip_id",
            "algorithm_version",
            "pass_index",
            name="uq_passes_trip_id_algorithm_version_pass_index",
        ),
    )
    op.create_index(
        "ix_passes_segment_id_algorithm_version", "passes", ["segment_id", "algorithm_version"]
    )

    op.create_table(
        "road_imports",
        sa.Column("import_id", BigId, autoincrement=True, nullable=False),
        sa.Column("source_format", sa.String(16), nullable=False),
        sa.Column("n_features", sa.Integer(), nullable=False),
        sa.Column("n_segments", sa.Integer(), nullable=False),
        sa.Column("n_new", sa.Integer(), nullable=False),
        sa.Column("created_at", UTCDateTime(), nullable=False),
        sa.PrimaryKeyConstraint("import_id", name="pk_road_imports"),
    )

    op.create_table(
        "segments",
        sa.Column("segment_id", sa.String(128), nullable=False),
        sa.Column("road_id", sa.String(128), nullable=False),
        sa.Column("length_m", sa.Float(), nullable=False),
        sa.Column("oneway", sa.Integer(), nullable=False),
        sa.Column("properties", sa.JSON(), nullable=False),
        sa.Column("geom", LineStringType(), nullable=False),
        sa.Column("min_lon", sa.Float(), nullable=False),
        sa.Column("min_lat", sa.Float(), nullable=False),
        sa.Column("max_lon", sa.Float(), nullable=False),
        sa.Column("max_lat", sa.Float(), nullable=False),
        sa.Column("import_id", BigId, nullable=False),
        sa.Column("dirty", sa.Boolean(), nullable=False),
        sa.Column("dirty_gen", sa.Integer(), nullable=False),
        sa.Column("clean_gen", sa.Integer(), nullable=False),
        sa.Column("updated_at", UTCDateTime(), nullable=False),
        sa.ForeignKeyConstraint(
            ["import_id"], ["road_imports.import_id"], name="fk_segments_import_id_road_imports"
        ),
        sa.PrimaryKeyConstraint("segment_id", name="pk_segments"),
    )
    op.create_index("ix_segments_bbox", "segments", ["min_lon", "max_lon", "min_lat", "max_lat"])
    op.create_index("ix_segments_dirty", "segments", ["dirty"])
    if postgres:
        op.create_index("ix_segments_geom", "segments", ["geom"], postgresql_using="gist")

    op.create_table(
        "segment_estimates",
        sa.Column("segment_id", sa.String(128), nullable=False),
        sa.Column("algorithm_version", sa.String(32), nullable=False),
        sa.Column("method", sa.String(16), nullable=False),
        sa.Column("length_m", sa.Float(), nullable=False),
        sa.Column("step_m", sa.Float(), nullable=False),
        sa.Column("grade_deg", sa.LargeBinary(), nullable=False),
        sa.Column("spread_deg", sa.LargeBinary(), nullable=False),
        sa.Column("n_obs", sa.LargeBinary(), nullable=False),
        sa.Column("anchors_deg", sa.LargeBinary(), nullable=False),
        sa.Column("n_trips", sa.Integer(), nullable=False),
        sa.Column("n_sources", sa.Integer(), nullable=False),
        sa.Column("n_devices", sa.Integer(), nullable=False),
        sa.Column("coverage", sa.Float(), nullable=False),
        sa.Column("source_weights", sa.JSON(), nullable=False),
        sa.Column("input_digest", sa.String(64), nullable=False),
        sa.Column("updated_at", UTCDateTime(), nullable=False),
        sa.ForeignKeyConstraint(
            ["segment_id"],
            ["segments.segment_id"],
            name="fk_segment_estimates_segment_id_segments",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("segment_id", name="pk_segment_estimates"),
    )
    op.create_index("ix_segment_estimates_n_devices", "segment_estimates", ["n_devices"])

    op.create_table(
        "aggregation_jobs",
        sa.Column("job_id", sa.String(32), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("scope_key", sa.String(64), nullable=False),
        sa.Column("segment_ids", sa.JSON(), nullable=True),
        sa.Column("n_segments", sa.Integer(), nullable=False),
        sa.Column("n_done", sa.Integer(), nullable=False),
        sa.Column("n_updated", sa.Integer(), nullable=False),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("lease_until", UTCDateTime(), nullable=True),
        sa.Column("created_at", UTCDateTime(), nullable=False),
        sa.Column("updated_at", UTCDateTime(), nullable=False),
        sa.Column("started_at", UTCDateTime(), nullable=True),
        sa.Column("finished_at", UTCDateTime(), nullable=True),
        sa.PrimaryKeyConstraint("job_id", name="pk_aggregation_jobs"),
    )
    op.create_index(
        "ix_aggregation_jobs_scope_key_status", "aggregation_jobs", ["scope_key", "status"]
    )


def downgrade() -> None:
    op.drop_table("aggregation_jobs")
    op.drop_table("segment_estimates")
    op.drop_table("segments")
    op.drop_table("road_imports")
    op.drop_table("passes")
    op.drop_table("trip_results")
    op.drop_table("trips")
    op.drop_table("devices")
