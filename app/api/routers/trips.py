"""Trip upload (devices) and trip status (the uploading device or an operator)."""

from __future__ import annotations

from functools import partial
from typing import Any

import anyio
import anyio.to_thread
from fastapi import APIRouter, Request, Response, status
from fastapi.concurrency import run_in_threadpool

from app.api.body import read_body_capped
from app.api.deps import (
    DatabaseDep,
    DeviceDep,
    DeviceOrOperatorDep,
    QueueDep,
    SessionDep,
    SettingsDep,
    UploadDeviceDep,
)
from app.api.errors import NotFoundError
from app.api.responses import FastJSONResponse
from app.api.schemas import TripAccepted, TripPublic
from app.processing.decode import (
    accepted_media_types,
    content_encoding_of,
    decode_upload,
    gzip_bytes,
    media_type_of,
)
from app.processing.jobs import PROCESS_TRIP, send_quietly
from app.processing.retention import delete_device_trip
from app.processing.uploads import accept_trip
from app.store import trips as store_trips
from app.trips.parse import TripLimits

router = APIRouter(prefix="/v1/trips", tags=["trips"])

_UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "description": "A roadgrade.trip/v1 document (CONTRACT.md section 1); "
        "`Content-Encoding: gzip` allowed.",
        "content": {
            "application/json": {
                "schema": {
                    "type": "object",
                    "required": ["schema", "trip_id", "device_id", "streams"],
                    "properties": {
                        "schema": {"type": "string", "enum": ["roadgrade.trip/v1"]},
                        "trip_id": {"type": "string"},
                        "device_id": {"type": "string"},
                        "vehicle_id": {"type": "string"},
                        "phone_model": {"type": "string"},
                        "streams": {"type": "object"},
                    },
                }
            }
        },
    }
}


def decode_limiter(app: Any, tokens: int) -> anyio.CapacityLimiter:
    """The process's limiter of concurrent upload decodes (created on first use)."""
    limiter = getattr(app.state, "decode_limiter", None)
    if limiter is None:
        limiter = anyio.CapacityLimiter(tokens)
        app.state.decode_limiter = limiter
    return limiter


@router.post(
    "",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=TripAccepted,
    openapi_extra=_UPLOAD_BODY,
    responses={
        400: {"description": "Corrupt gzip or invalid JSON"},
        401: {"description": "No or invalid token"},
        403: {"description": "Not a device token"},
        409: {"description": "The trip_id exists with other content"},
        413: {"description": "Body, or decompressed body, above the cap"},
        415: {
            "description": f"Content-Type not one of {accepted_media_types()}, or a "
            "Content-Encoding other than gzip/identity"
        },
        422: {"description": "Schema error; detail[0].loc names the failing field"},
    },
)
async def upload_trip(
    request: Request,
    device: UploadDeviceDep,
    settings: SettingsDep,
    db: DatabaseDep,
    queue: QueueDep,
) -> FastJSONResponse:
    """Upload a trip. The raw body is committed before the 202; processing is in background."""
    media_type = media_type_of(request.headers.get("content-type"))
    encoding = content_encoding_of(request.headers.get("content-encoding"))
    payload = await read_body_capped(request, settings.limits.max_upload_bytes)
    limits = TripLimits(max_decompressed_bytes=settings.limits.max_decompressed_bytes)
    assert device.device_id is not None
    # a converted export (a Sensor Logger zip) becomes a trip of the uploading token's device;
    # decoding holds many times the trip's size, so only a few run at once
    upload = await anyio.to_thread.run_sync(
        partial(decode_upload, payload, media_type, encoding, limits, device_id=device.device_id),
        limiter=decode_limiter(request.app, settings.limits.max_concurrent_decodes),
    )
    # A gzip upload is stored as sent (its decompressed bytes are what raw_sha256 hashes).
    raw_gzip = payload if encoding == "gzip" else await run_in_threadpool(gzip_bytes, upload.body)
    accepted = await run_in_threadpool(accept_trip, db, device.device_id, upload, raw_gzip)
    if accepted.created:
        await run_in_threadpool(send_quietly, queue, PROCESS_TRIP, trip_id=accepted.trip_id)
    body = TripAccepted(
        trip_id=accepted.trip_id, status=accepted.status, duplicate=not accepted.created
    )
    return FastJSONResponse(body.model_dump(), status_code=status.HTTP_202_ACCEPTED)


@router.get("/{trip_id}", response_model=TripPublic, responses={404: {"description": "Unknown"}})
def get_trip(trip_id: str, principal: DeviceOrOperatorDep, session: SessionDep) -> TripPublic:
    """Status of a trip: queued | processing | processed | rejected (with the reason)."""
    row = store_trips.get(session, trip_id)
    # Another device's trip is indistinguishable from a missing one.
    if row is None or (principal.kind == "device" and row.device_id != principal.device_id):
        raise NotFoundError(f"no trip {trip_id!r}")
    return TripPublic.model_validate(row)


@router.delete(
    "/{trip_id}",
    status_code=status.HTTP_204_NO_CONTENT,
    responses={
        401: {"description": "No or invalid token"},
        403: {"description": "Not a device token"},
        404: {"description": "Unknown trip, or another device's"},
    },
)
def delete_trip(trip_id: str, device: DeviceDep, db: DatabaseDep) -> Response:
    """Delete one of this device's trips: its raw data, results and passes. The segments it
    contributed to are re-aggregated without it at the next aggregation run."""
    assert device.device_id is not None
    if not delete_device_trip(db, device.device_id, trip_id):
        raise NotFoundError(f"no trip {trip_id!r}")
    return Response(status_code=status.HTTP_204_NO_CONTENT)
