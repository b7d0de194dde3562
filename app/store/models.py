"""Typed SQLAlchemy 2 models. The Alembic migrations in migrations/ create exactly these tables.

Results are keyed by (trip_id, algorithm_version) so that a trip can be reprocessed with a new
algorithm without losing the old results; profiles are compact array blobs (see `codec`).
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

import shapely
from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, deferred, mapped_column

from app.store.types import LineStringType, UTCDateTime

NAMING_CONVENTION = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

# SQLite only auto-increments INTEGER PRIMARY KEY, not BIGINT.
BigId = BigInteger().with_variant(Integer(), "sqlite")


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class TripStatus:
    QUEUED = "queued"
    PROCESSING = "processing"
    PROCESSED = "processed"
    REJECTED = "rejected"
    ALL = (QUEUED, PROCESSING, PROCESSED, REJECTED)
    FINAL = (PROCESSED, REJECTED)


class JobStatus:
    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    ACTIVE = (QUEUED, RUNNING)


class Device(Base):
    """A phone (or fleet gateway) allowed to upload; its bearer token is stored as sha256 hex."""

    __tablename__ = "devices"

    device_id: Mapped[str] = mapped_column(String(64), primary_key=True)
    label: Mapped[str] = mapped_column(String(200))
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())
    revoked_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)


class TripRow(Base):
    """An uploaded trip: the raw body (gzip) and its processing state."""

    __tablename__ = "trips"

    trip_id: Mapped[str] = mapped_column(String(128), primary_key=True)
    device_id: Mapped[str] = mapped_column(ForeignKey("devices.device_id"), index=True)
    reported_device_id: Mapped[str] = mapped_column(String(128))
    vehicle_id: Mapped[str | None] = mapped_column(String(128), nullable=True)
    content_type: Mapped[str] = mapped_column(String(100))
    # gzip of the body as decoded from the transfer (the decompressed bytes hash to raw_sha256)
    raw_gzip: Mapped[bytes] = deferred(mapped_column(LargeBinary(), nullable=False))
    raw_sha256: Mapped[str] = mapped_column(String(64))
    raw_size_bytes: Mapped[int] = mapped_column(BigInteger())
    status: Mapped[str] = mapped_column(String(16))
    reason: Mapped[str | None] = mapped_column(Text(), nullable=True)
    summary: Mapped[dict[str, Any] | None] = mapped_column(JSON(), nullable=True)
    attempts: Mapped[int] = mapped_column(Integer(), default=0)
    lease_token: Mapped[str | None] = mapped_column(String(32), nullable=True)
    lease_until: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    algorithm_version: Mapped[str | None] = mapped_column(String(32), nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime())
    processed_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    # set when the retention job emptied raw_gzip; the row, its hash and its derived passes
    # stay (docs/service.md, "Privacy")
    raw_deleted_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)

    __table_args__ = (
        Index("ix_trips_status_updated_at", "status", "updated_at"),
        Index("ix_trips_raw_deleted_at_created_at", "raw_deleted_at", "created_at"),
    )


class TripResultRow(Base):
    """The per-trip stage's outcome for one algorithm version."""

    __tablename__ = "trip_results"

    trip_id: Mapped[str] = mapped_column(
        ForeignKey("trips.trip_id", ondelete="CASCADE"), primary_key=True
    )
    algorithm_version: Mapped[str] = mapped_column(String(32), primary_key=True)
    status: Mapped[str] = mapped_column(String(16))
    reason: Mapped[str | None] = mapped_column(Text(), nullable=True)
    source_id: Mapped[str] = mapped_column(String(300))
    offset_deg: Mapped[float] = mapped_column(Float())
    offset_method: Mapped[str] = mapped_column(String(32))
    n_passes: Mapped[int] = mapped_column(Integer())
    summary: Mapped[dict[str, Any]] = mapped_column(JSON())
    processed_at: Mapped[datetime] = mapped_column(UTCDateTime())


class PassRow(Base):
    """One trip's traversal of one segment (`PassProduct`), arrays as float32 blobs."""

    __tablename__ = "passes"

    id: Mapped[int] = mapped_column(BigId, primary_key=True, autoincrement=True)
    trip_id: Mapped[str] = mapped_column(ForeignKey("trips.trip_id", ondelete="CASCADE"))
    algorithm_version: Mapped[str] = mapped_column(String(32))
    pass_index: Mapped[int] = mapped_column(Integer())
    segment_id: Mapped[str] = mapped_column(String(128))
    source_id: Mapped[str] = mapped_column(String(300))
    direction: Mapped[int] = mapped_column(Integer())
    profile_i0: Mapped[int] = mapped_column(Integer())
    profile_step_m: Mapped[float] = mapped_column(Float())
    anchor_i0: Mapped[int] = mapped_column(Integer())
    anchor_step_m: Mapped[float] = mapped_column(Float())
    t_start_s: Mapped[float] = mapped_column(Float())
    t_end_s: Mapped[float] = mapped_column(Float())
    offset_deg: Mapped[float] = mapped_column(Float())  # Sec. 4.2 offset of this pass
    gyro_deg: Mapped[bytes] = mapped_column(LargeBinary())
    time_s: Mapped[bytes] = mapped_column(LargeBinary())
    indiv_deg: Mapped[bytes] = mapped_column(LargeBinary())
    anchor_deg: Mapped[bytes] = mapped_column(LargeBinary())
    dem_grade_deg: Mapped[bytes] = mapped_column(LargeBinary())
    similarity: Mapped[bytes] = mapped_column(LargeBinary())
    # moving time per profile bin; NULL for passes stored before it (drift then in distance)
    moving_time_s: Mapped[bytes | None] = mapped_column(LargeBinary(), nullable=True)

    __table_args__ = (
        UniqueConstraint("trip_id", "algorithm_version", "pass_index"),
        Index("ix_passes_segment_id_algorithm_version", "segment_id", "algorithm_version"),
    )


class RoadImportRow(Base):
    """One road network upload; the latest import id is the network's revision."""

    __tablename__ = "road_imports"

    import_id: Mapped[int] = mapped_column(BigId, primary_key=True, autoincrement=True)
    source_format: Mapped[str] = mapped_column(String(16))
    n_features: Mapped[int] = mapped_column(Integer())
    n_segments: Mapped[int] = mapped_column(Integer())
    n_new: Mapped[int] = mapped_column(Integer())
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())


class SegmentRow(Base):
    """A road segment (between intersections), with its dirty flag for the aggregation.

    `dirty_gen` counts the changes to the segment's passes; the aggregation records in
    `clean_gen` the generation it read, so a pass written during an aggregation leaves the
    segment dirty for the next run instead of being lost.
    """

    __tablename__ = "segments"

    segment_id: Mapped[str] = mapped_column(String(128), primary_key=True)
    road_id: Mapped[str] = mapped_column(String(128))
    length_m: Mapped[float] = mapped_column(Float())
    # 0 both ways, 1 only in the geometry's direction, -1 only against it (app.roads.Segment)
    oneway: Mapped[int] = mapped_column(Integer())
    properties: Mapped[dict[str, Any]] = mapped_column(JSON())
    geom: Mapped[shapely.LineString] = mapped_column(LineStringType())
    min_lon: Mapped[float] = mapped_column(Float())
    min_lat: Mapped[float] = mapped_column(Float())
    max_lon: Mapped[float] = mapped_column(Float())
    max_lat: Mapped[float] = mapped_column(Float())
    import_id: Mapped[int] = mapped_column(ForeignKey("road_imports.import_id"))
    dirty: Mapped[bool] = mapped_column(Boolean(), default=False)
    dirty_gen: Mapped[int] = mapped_column(Integer(), default=0)
    clean_gen: Mapped[int] = mapped_column(Integer(), default=0)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime())

    __table_args__ = (
        Index("ix_segments_bbox", "min_lon", "max_lon", "min_lat", "max_lat"),
        Index("ix_segments_dirty", "dirty"),
        # GiST index for the bbox queries; SQLite has the min/max columns instead.
        Index("ix_segments_geom", "geom", postgresql_using="gist").ddl_if(dialect="postgresql"),
    )


class SegmentEstimateRow(Base):
    """The aggregated profile of one segment (`SegmentEstimate`), arrays as float32 blobs.

    `n_devices` counts the distinct *registered* devices (tokens) behind the passes; it is what
    the k-anonymity threshold (settings.min_devices) is applied to when reading.
    """

    __tablename__ = "segment_estimates"

    segment_id: Mapped[str] = mapped_column(
        ForeignKey("segments.segment_id", ondelete="CASCADE"), primary_key=True
    )
    algorithm_version: Mapped[str] = mapped_column(String(32))
    method: Mapped[str] = mapped_column(String(16))
    length_m: Mapped[float] = mapped_column(Float())
    step_m: Mapped[float] = mapped_column(Float())
    grade_deg: Mapped[bytes] = mapped_column(LargeBinary())
    spread_deg: Mapped[bytes] = mapped_column(LargeBinary())
    n_obs: Mapped[bytes] = mapped_column(LargeBinary())
    anchors_deg: Mapped[bytes] = mapped_column(LargeBinary())
    n_trips: Mapped[int] = mapped_column(Integer())
    n_sources: Mapped[int] = mapped_column(Integer())
    n_devices: Mapped[int] = mapped_column(Integer(), index=True)
    coverage: Mapped[float] = mapped_column(Float())
    # the profile's summary, stored at aggregation so that maps and lists need no array:
    # SegmentEstimate.mean_grade_deg and .max_grade_deg (NULL without a known bin)
    mean_grade_deg: Mapped[float | None] = mapped_column(Float(), nullable=True)
    max_grade_deg: Mapped[float | None] = mapped_column(Float(), nullable=True)
    source_weights: Mapped[dict[str, float]] = mapped_column(JSON())
    input_digest: Mapped[str] = mapped_column(String(64))
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime())


class SegmentFeatureRow(Base):
    """The published GeoJSON Feature of one estimate, serialised once (at aggregation) so that
    reads send stored bytes instead of decoding profiles per request.

    Valid while `input_digest` equals the estimate's; the store rewrites it whenever the
    estimate or the segment changes, and readers fall back to serialising the columns when it
    is missing or stale. `etag` / `profile_etag` are the strong validators of the two bodies.
    """

    __tablename__ = "segment_features"

    segment_id: Mapped[str] = mapped_column(
        ForeignKey("segment_estimates.segment_id", ondelete="CASCADE"), primary_key=True
    )
    input_digest: Mapped[str] = mapped_column(String(64))
    feature_json: Mapped[bytes] = mapped_column(LargeBinary())
    etag: Mapped[str] = mapped_column(String(64))
    profile_feature_json: Mapped[bytes] = mapped_column(LargeBinary())
    profile_etag: Mapped[str] = mapped_column(String(64))
    built_at: Mapped[datetime] = mapped_column(UTCDateTime())


class AggregationJobRow(Base):
    """An operator's aggregation request: queued -> running -> succeeded | failed."""

    __tablename__ = "aggregation_jobs"

    job_id: Mapped[str] = mapped_column(String(32), primary_key=True)
    status: Mapped[str] = mapped_column(String(16))
    scope_key: Mapped[str] = mapped_column(String(64))
    segment_ids: Mapped[list[str] | None] = mapped_column(JSON(), nullable=True)
    n_segments: Mapped[int] = mapped_column(Integer(), default=0)
    n_done: Mapped[int] = mapped_column(Integer(), default=0)
    n_updated: Mapped[int] = mapped_column(Integer(), default=0)
    error: Mapped[str | None] = mapped_column(Text(), nullable=True)
    lease_until: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime())
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)

    __table_args__ = (Index("ix_aggregation_jobs_scope_key_status", "scope_key", "status"),)


class AggregationChunkRow(Base):
    """One chunk of an aggregation job: segments that one task aggregates. The job succeeds
    when its last chunk does; its progress is the sum of its chunks'."""

    __tablename__ = "aggregation_chunks"

    job_id: Mapped[str] = mapped_column(
        ForeignKey("aggregation_jobs.job_id", ondelete="CASCADE"), primary_key=True
    )
    chunk_index: Mapped[int] = mapped_column(Integer(), primary_key=True)
    segment_ids: Mapped[list[str]] = mapped_column(JSON())
    status: Mapped[str] = mapped_column(String(16))  # queued | succeeded
    n_done: Mapped[int] = mapped_column(Integer(), default=0)
    n_updated: Mapped[int] = mapped_column(Integer(), default=0)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime())


class PushSessionStatus:
    """open: batches are added; due for finalisation at `due_at`. closing: a finaliser holds it
    until `due_at` (a lease). closed: it became a trip (`trip_id`)."""

    OPEN = "open"
    CLOSING = "closing"
    CLOSED = "closed"


class PushSessionRow(Base):
    """One part of a Sensor Logger HTTP Push recording (device + sessionId).

    A session is open while batches arrive and is closed into one trip when the device starts a
    new sessionId or falls silent for the idle timeout: `due_at` is when the finaliser takes it
    (last batch + idle timeout, or at once). A batch that arrives after its session was closed
    opens the next `part` (a phone that lost the network for longer than the timeout), which
    becomes a trip of its own.
    """

    __tablename__ = "push_sessions"

    id: Mapped[int] = mapped_column(BigId, primary_key=True, autoincrement=True)
    device_id: Mapped[str] = mapped_column(ForeignKey("devices.device_id"))
    session_id: Mapped[str] = mapped_column(String(128))
    part: Mapped[int] = mapped_column(Integer())
    status: Mapped[str] = mapped_column(String(16))
    reported_device_id: Mapped[str | None] = mapped_column(String(128), nullable=True)
    n_messages: Mapped[int] = mapped_column(Integer(), default=0)
    n_bytes: Mapped[int] = mapped_column(BigInteger(), default=0)
    # the push sensor names seen so far (lower case), to tell the user what is not enabled
    sensors: Mapped[list[str]] = mapped_column(JSON())
    # the 499 text last shown to the user for this session, if any
    notice: Mapped[str | None] = mapped_column(Text(), nullable=True)
    close_reason: Mapped[str | None] = mapped_column(String(32), nullable=True)
    trip_id: Mapped[str | None] = mapped_column(String(128), nullable=True)
    first_seen_at: Mapped[datetime] = mapped_column(UTCDateTime())
    last_seen_at: Mapped[datetime] = mapped_column(UTCDateTime())
    due_at: Mapped[datetime] = mapped_column(UTCDateTime())
    closed_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)

    __table_args__ = (
        UniqueConstraint("device_id", "session_id", "part"),
        Index("ix_push_sessions_status_due_at", "status", "due_at"),
        Index("ix_push_sessions_device_id_status", "device_id", "status"),
    )


class PushMessageRow(Base):
    """One HTTP Push batch as received (gzip of the JSON body), unique per device+session+id.

    `body_gzip` is cleared once the batch's session part has become a trip (the trip's raw body
    then holds the data); the row stays so that a late retry of the batch is still a duplicate.
    """

    __tablename__ = "push_messages"

    id: Mapped[int] = mapped_column(BigId, primary_key=True, autoincrement=True)
    device_id: Mapped[str] = mapped_column(ForeignKey("devices.device_id"))
    session_id: Mapped[str] = mapped_column(String(128))
    message_id: Mapped[int] = mapped_column(BigInteger())
    part: Mapped[int] = mapped_column(Integer())
    body_gzip: Mapped[bytes | None] = deferred(mapped_column(LargeBinary(), nullable=True))
    body_sha256: Mapped[str] = mapped_column(String(64))
    n_bytes: Mapped[int] = mapped_column(Integer())
    received_at: Mapped[datetime] = mapped_column(UTCDateTime())

    __table_args__ = (
        UniqueConstraint("device_id", "session_id", "message_id"),
        Index("ix_push_messages_device_id_session_id_part", "device_id", "session_id", "part"),
    )


class TripFingerprintRow(Base):
    """The vibration fingerprint of a processed trip (app.estimation.plausibility), kept to
    recognise a later upload that replays it; int8 bins at `rate_hz`, no position, no clock."""

    __tablename__ = "trip_fingerprints"

    trip_id: Mapped[str] = mapped_column(
        ForeignKey("trips.trip_id", ondelete="CASCADE"), primary_key=True
    )
    rate_hz: Mapped[float] = mapped_column(Float())
    fingerprint: Mapped[bytes] = mapped_column(LargeBinary())
    created_at: Mapped[datetime] = mapped_column(UTCDateTime())
