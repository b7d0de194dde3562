"""Operator endpoints: devices, road networks, aggregations, reprocessing, counts."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, ConfigDict

from app.api.body import read_body_capped
from app.api.deps import (
    ContextDep,
    DatabaseDep,
    OperatorDep,
    QueueDep,
    SessionDep,
    SettingsDep,
    reads_of,
)
from app.api.errors import NotFoundError
from app.api.responses import FastJSONResponse
from app.api.schemas import (
    AggregationCreate,
    AggregationJobPublic,
    DeviceCreate,
    DeviceIssued,
    DevicePublic,
    ReadMemoPublic,
    ReprocessAccepted,
    RoadImportPublic,
    StatsPublic,
)
from app.processing.aggregation import request_job
from app.processing.decode import content_encoding_of, gunzip_capped
from app.processing.roads import ROAD_MEDIA_TYPES, import_roads, road_media_type
from app.processing.trip_manager import TripManager
from app.store import TripStatus, utcnow
from app.store import devices as store_devices
from app.store import jobs as store_jobs
from app.store import segments as store_segments
from app.store import trips as store_trips
from app.version import ALGORITHM_VERSION

router = APIRouter(prefix="/v1/admin", tags=["admin"])


@router.post("/devices", status_code=status.HTTP_201_CREATED, response_model=DeviceIssued)
def create_device(body: DeviceCreate, _: OperatorDep, session: SessionDep) -> DeviceIssued:
    """Register a device; its token is in this answer only (the store keeps a hash)."""
    device, token = store_devices.create_device(session, body.label, utcnow())
    session.commit()
    return DeviceIssued(
        device_id=device.device_id, label=device.label, token=token, created_at=device.created_at
    )


@router.get("/devices", response_model=list[DevicePublic])
def list_devices(_: OperatorDep, session: SessionDep) -> list[DevicePublic]:
    return [DevicePublic.model_validate(d) for d in store_devices.list_devices(session)]


@router.delete(
    "/devices/{device_id}",
    status_code=status.HTTP_204_NO_CONTENT,
    responses={404: {"description": "Unknown device"}},
)
def revoke_device(device_id: str, _: OperatorDep, session: SessionDep) -> Response:
    """Revoke a device token: it is refused (401) from the next request on."""
    if store_devices.revoke(session, device_id, utcnow()) is None:
        raise NotFoundError(f"no device {device_id!r}")
    session.commit()
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.post(
    "/roads",
    status_code=status.HTTP_201_CREATED,
    response_model=RoadImportPublic,
    openapi_extra={
        "requestBody": {
            "required": True,
            "description": "GeoJSON FeatureCollection of LineStrings (CONTRACT.md section 2), "
            "or OSM XML / PBF.",
            "content": {
                m: {"schema": {"type": "string", "format": "binary"}} for m in ROAD_MEDIA_TYPES
            },
        }
    },
    responses={
        413: {"description": "Too large"},
        415: {"description": "Unknown type"},
        422: {"description": "Not a usable road network"},
    },
)
async def import_road_network(
    request: Request, _: OperatorDep, settings: SettingsDep, db: DatabaseDep
) -> FastJSONResponse:
    """Import (or update) the road network; segment ids are stable across re-imports."""
    media_type = road_media_type(request.headers.get("content-type"))
    encoding = content_encoding_of(request.headers.get("content-encoding"))
    payload = await read_body_capped(request, settings.limits.max_roads_bytes)
    if encoding == "gzip":
        payload = await run_in_threadpool(gunzip_capped, payload, settings.limits.max_roads_bytes)
    stats = await run_in_threadpool(import_roads, db, payload, media_type)
    return FastJSONResponse(
        RoadImportPublic(**stats.__dict__).model_dump(), status_code=status.HTTP_201_CREATED
    )


@router.post(
    "/aggregations",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=AggregationJobPublic,
    responses={422: {"description": "Unknown segment ids"}},
)
def start_aggregation(
    _: OperatorDep, db: DatabaseDep, queue: QueueDep, body: AggregationCreate | None = None
) -> AggregationJobPublic:
    """Re-aggregate all segments, or some; a job already queued or running for the same
    segments is returned instead of a new one."""
    ids = None if body is None else body.segment_ids
    return AggregationJobPublic.model_validate(request_job(db, queue, ids))


@router.get(
    "/aggregations/{job_id}",
    response_model=AggregationJobPublic,
    responses={404: {"description": "Unknown job"}},
)
def get_aggregation(job_id: str, _: OperatorDep, session: SessionDep) -> AggregationJobPublic:
    job = store_jobs.get(session, job_id)
    if job is None:
        raise NotFoundError(f"no aggregation job {job_id!r}")
    return AggregationJobPublic.model_validate(job)


@router.post(
    "/trips/{trip_id}/reprocess",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=ReprocessAccepted,
    responses={404: {"description": "Unknown trip"}},
)
def reprocess_trip(
    trip_id: str, _: OperatorDep, ctx: ContextDep, queue: QueueDep
) -> ReprocessAccepted:
    """Run the per-trip stage again (e.g. after an algorithm or road network change)."""
    done = TripManager(ctx).reprocess(queue, [trip_id])
    if done.missing:
        raise NotFoundError(f"no trip {trip_id!r}")
    return ReprocessAccepted(
        trip_id=trip_id, status=TripStatus.QUEUED if done.queued else TripStatus.PROCESSING
    )


@router.get("/stats", response_model=StatsPublic)
def stats(
    request: Request, _: OperatorDep, session: SessionDep, settings: SettingsDep
) -> StatsPublic:
    """Counts for dashboards and the demo's progress bar; `read_memo`: the answering API
    process's memo of public reads (absent where there is none)."""
    total, published = store_segments.estimate_counts(session, settings.privacy.min_devices)
    memo = reads_of(request).memo
    read_memo = None
    if memo is not None:
        read_memo = ReadMemoPublic(
            listening=memo.listening, size_bytes=memo.size_bytes, **memo.stats.__dict__
        )
    return StatsPublic(
        trips=store_trips.status_counts(session),
        segments=store_segments.count(session),
        dirty_segments=store_segments.count_dirty(session),
        estimates=total,
        published_segments=published,
        min_devices=settings.privacy.min_devices,
        algorithm_version=ALGORITHM_VERSION,
        read_memo=read_memo,
    )


class TripListItem(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    trip_id: str
    device_id: str
    status: str
    reason: str | None
    attempts: int
    content_type: str
    raw_size_bytes: int
    created_at: datetime
    updated_at: datetime
    processed_at: datetime | None


TripStatusName = Literal["queued", "processing", "processed", "rejected"]
JobStatusName = Literal["queued", "running", "succeeded", "failed"]


@router.get("/trips", response_model=list[TripListItem])
def list_trips(
    _: OperatorDep,
    session: SessionDep,
    status: Annotated[TripStatusName | None, Query(description="Only this status")] = None,
    device_id: Annotated[str | None, Query(max_length=64)] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> list[TripListItem]:
    """Trips, most recently changed first (for the operator view of the map page)."""
    rows = store_trips.list_recent(session, status=status, device_id=device_id, limit=limit)
    return [TripListItem.model_validate(r) for r in rows]


@router.get("/aggregations", response_model=list[AggregationJobPublic])
def list_aggregations(
    _: OperatorDep,
    session: SessionDep,
    status: Annotated[JobStatusName | None, Query(description="Only this status")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 50,
) -> list[AggregationJobPublic]:
    """Aggregation jobs, newest first."""
    rows = store_jobs.list_recent(session, status=status, limit=limit)
    return [AggregationJobPublic.model_validate(j) for j in rows]
