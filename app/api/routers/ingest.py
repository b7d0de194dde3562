"""Sensor Logger HTTP Push, live from the phone (`POST /v1/ingest/sensorlogger`).

Sensor Logger shows nothing of a 4xx; it shows the text of a **499** answer to the user (once
per recording). So everything the user must fix (a missing or revoked token, a sensor that is
off, batches too large) is a 499 with one short line of text; a well-formed batch is stored and
answered 200 at once, without decoding its samples (app.processing.push).
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import PlainTextResponse
from pydantic import BaseModel, ConfigDict, Field

from app.api.body import read_body_capped
from app.api.deps import (
    DatabaseDep,
    OperatorDep,
    QueueDep,
    SessionDep,
    SettingsDep,
    _is_operator,
    get_ratelimiter,
)
from app.api.ratelimit import TooManyRequestsError
from app.api.responses import FastJSONResponse
from app.processing import push
from app.processing.decode import BodyTooLargeError, content_encoding_of, gunzip_capped
from app.processing.jobs import FINALISE_PUSH_SESSIONS, send_quietly
from app.store import Database
from app.store import devices as store_devices
from app.store import push as store_push

router = APIRouter(prefix="/v1/ingest", tags=["ingest"])
admin_router = APIRouter(prefix="/v1/admin", tags=["admin"])

USER_NOTICE = 499
NO_TOKEN = (
    "roadgrade: no device token; add the header 'Authorization: Bearer <token>' "
    "or '?token=<token>' to the push URL"
)
BAD_TOKEN = "roadgrade: this device token is unknown or revoked; ask the operator for a new one"
OPERATOR_TOKEN = "roadgrade: this is an operator token; push with a device token"
TOO_FAST = "roadgrade: too many batches per minute; set a longer push interval"


class PushStored(BaseModel):
    status: str  # stored | duplicate
    trip_id: str


def _notice(text: str) -> PlainTextResponse:
    return PlainTextResponse(text, status_code=USER_NOTICE)


def _token(request: Request, query_token: str | None) -> str | None:
    header = request.headers.get("authorization")
    if header:
        scheme, _, value = header.partition(" ")
        if scheme.lower() == "bearer" and value.strip():
            return value.strip()
    if query_token and query_token.strip():
        return query_token.strip()
    return None


def _device_of(db: Database, token: str) -> str | None:
    with db.unit_of_work(write=False) as session:
        device = store_devices.find_by_token(session, token)
        return None if device is None else device.device_id


@router.post(
    "/sensorlogger",
    response_model=PushStored,
    openapi_extra={
        "requestBody": {
            "required": True,
            "description": "One Sensor Logger HTTP Push batch: {messageId, sessionId, deviceId, "
            "payload: [{name, time (ns), values}]}.",
            "content": {"application/json": {"schema": {"type": "object"}}},
        }
    },
    responses={
        400: {"description": "Not a Sensor Logger push body"},
        415: {"description": "A Content-Encoding other than gzip/identity"},
        USER_NOTICE: {
            "description": "Something the user must fix, as one line of text that Sensor "
            "Logger shows: no/unknown/revoked token, a required sensor is off, batch too "
            "large, batches too frequent",
            "content": {"text/plain": {"schema": {"type": "string"}}},
        },
    },
)
async def ingest_sensorlogger(
    request: Request,
    settings: SettingsDep,
    db: DatabaseDep,
    queue: QueueDep,
    token: Annotated[
        str | None,
        Query(description="The device token, for phones that cannot set an Authorization header"),
    ] = None,
) -> FastJSONResponse | PlainTextResponse:
    """Store one push batch durably and answer at once; sessions become trips when the phone
    starts a new recording or after ROADGRADE_PUSH_IDLE_S of silence."""
    secret = _token(request, token)
    if secret is None:
        return _notice(NO_TOKEN)
    if _is_operator(secret, settings.api.operator_tokens):
        return _notice(OPERATOR_TOKEN)
    device_id = await run_in_threadpool(_device_of, db, secret)
    if device_id is None:
        return _notice(BAD_TOKEN)
    limiter = get_ratelimiter(request)
    try:
        # the device's request limit (ROADGRADE_RATE_LIMIT_REQUESTS_PER_MIN), told as a 499
        limiter.check(limiter.requests, device_id)
    except TooManyRequestsError:
        return _notice(TOO_FAST)
    limits = push.PushLimits.from_settings(settings)
    encoding = content_encoding_of(request.headers.get("content-encoding"))
    too_large = (
        f"roadgrade: push batches are limited to {limits.max_batch_bytes >> 20} MiB; "
        "set a shorter push interval"
    )
    try:
        body = await read_body_capped(request, limits.max_batch_bytes)
        if encoding == "gzip":
            body = await run_in_threadpool(gunzip_capped, body, limits.max_batch_bytes)
    except BodyTooLargeError:
        return _notice(too_large)
    header = await run_in_threadpool(push.parse_batch, body)
    stored = await run_in_threadpool(push.store_batch, db, device_id, body, header, limits)
    if stored.parts_due_now:
        await run_in_threadpool(send_quietly, queue, FINALISE_PUSH_SESSIONS)
    if stored.notice is not None:
        return _notice(stored.notice)
    answer = PushStored(
        status="duplicate" if stored.duplicate else "stored", trip_id=stored.trip_id
    )
    return FastJSONResponse(answer.model_dump())


class PushSessionPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    device_id: str
    session_id: str
    part: int
    status: str = Field(description="open | closing | closed")
    n_messages: int
    n_bytes: int
    sensors: list[str] = Field(description="Push sensor names seen in the part's batches")
    notice: str | None = Field(description="The 499 text shown to the user, if any")
    close_reason: str | None = Field(description="new_session | size; null: idle timeout")
    trip_id: str | None = Field(description="The trip the part became, once closed")
    first_seen_at: datetime
    last_seen_at: datetime
    due_at: datetime = Field(description="When the finaliser takes the part (or its lease ends)")
    closed_at: datetime | None


class PushSessionList(BaseModel):
    sessions: list[PushSessionPublic]
    counts: dict[str, int]


@admin_router.get("/push-sessions", response_model=PushSessionList)
def list_push_sessions(
    _: OperatorDep,
    session: SessionDep,
    status: Annotated[
        Literal["open", "closing", "closed"] | None, Query(description="Only this status")
    ] = None,
    device_id: Annotated[str | None, Query(max_length=64)] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> PushSessionList:
    """Sensor Logger push sessions (one row per part), most recently active first."""
    rows = store_push.list_parts(
        session, device_id=device_id, statuses=[status] if status else None, limit=limit
    )
    return PushSessionList(
        sessions=[PushSessionPublic.model_validate(r) for r in rows],
        counts=store_push.status_counts(session),
    )
