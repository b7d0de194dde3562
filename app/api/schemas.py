"""Request and response bodies (pydantic v2): `XCreate` in, `XPublic` out."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, Field


class TripAccepted(BaseModel):
    trip_id: str
    status: str = Field(description="queued | processing | processed | rejected")
    duplicate: bool = Field(
        False, description="True when this exact trip was already uploaded (nothing new stored)"
    )


class TripPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    trip_id: str
    device_id: str
    status: str = Field(description="queued | processing | processed | rejected")
    reason: str | None = Field(None, description="Why the trip was rejected (human-readable)")
    summary: dict[str, Any] | None = Field(
        None,
        description="segments_covered, anchors_found, calibration_quality, offset_deg, ... "
        "once processed",
    )
    attempts: int
    algorithm_version: str | None
    created_at: datetime
    updated_at: datetime
    processed_at: datetime | None


class DeviceCreate(BaseModel):
    label: str = Field(min_length=1, max_length=200)


class DeviceIssued(BaseModel):
    device_id: str
    label: str
    token: str = Field(description="The bearer token: shown only in this answer")
    created_at: datetime


class DevicePublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    device_id: str
    label: str
    created_at: datetime
    revoked_at: datetime | None


class AggregationCreate(BaseModel):
    segment_ids: list[str] | None = Field(
        None, max_length=100_000, description="Segments to re-aggregate; all when omitted"
    )


class AggregationJobPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    job_id: str
    status: str = Field(description="queued | running | succeeded | failed")
    n_segments: int
    n_done: int
    n_updated: int
    error: str | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


class RoadImportPublic(BaseModel):
    import_id: int
    source_format: str
    n_features: int
    n_segments: int
    n_new: int
    n_updated: int


class ReprocessAccepted(BaseModel):
    trip_id: str
    status: str


class GradePublic(BaseModel):
    segment_id: str
    distance_along_m: float = Field(description="Metres from the segment's first coordinate")
    distance_to_segment_m: float
    direction: str = Field(description="forward: along the geometry; backward: against it")
    segment_bearing_deg: float = Field(description="Direction of travel on the segment")
    grade_deg: float | None = Field(description="Grade for that direction; positive = uphill")
    spread_deg: float | None
    n_trips: int
    n_devices: int
    updated_at: datetime


class ProfilePublic(BaseModel):
    step_m: float
    grade_deg: list[float | None]
    spread_deg: list[float | None] | None = None
    n_obs: list[float | None] | None = None


class SegmentProperties(BaseModel):
    segment_id: str
    road_id: str
    length_m: float
    n_trips: int
    n_devices: int
    n_sources: int
    coverage: float
    method: str
    algorithm_version: str
    updated_at: datetime
    profile: ProfilePublic | None = None


class LineStringGeometry(BaseModel):
    type: str = "LineString"
    coordinates: list[list[float]]


class SegmentFeature(BaseModel):
    type: str = "Feature"
    id: str
    geometry: LineStringGeometry
    properties: SegmentProperties


class SegmentCollection(BaseModel):
    type: str = "FeatureCollection"
    features: list[SegmentFeature]
    numberReturned: int  # noqa: N815  (OGC API - Features member name)
    next_cursor: str | None
    links: list[dict[str, str]]


class ReadMemoPublic(BaseModel):
    """The read memo of the API process that answered (`app.store.memo`; PostgreSQL only)."""

    listening: bool
    size_bytes: int
    hits: int
    misses: int
    kept: int
    refused: int
    invalidations: int
    clears: int
    stale_hits: int = 0  # of `hits`: past their life, served while being refreshed


class StatsPublic(BaseModel):
    trips: dict[str, int]
    segments: int
    dirty_segments: int
    estimates: int
    published_segments: int
    min_devices: int
    algorithm_version: str
    read_memo: ReadMemoPublic | None = None
