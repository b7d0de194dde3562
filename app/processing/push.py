"""Sensor Logger HTTP Push: keep batches as they arrive, turn finished sessions into trips.

Sensor Logger POSTs one batch per push period, ``{"messageId", "sessionId", "deviceId",
"payload": [...]}`` (../shared/FORMATS.md). Batches come out of order and may be retried, and
the end of a recording is not signalled, so:

- `store_batch` only validates the envelope and stores the batch (gzip) under its device,
  session and messageId; a repeated messageId is a no-op. Nothing is assembled while the phone
  waits for its answer.
- A session *part* is finalised when it is due: the device started a new sessionId, the part
  grew past ``push_max_session_bytes``, or nothing arrived for ``push_idle_s``. The finaliser
  (`finalise_push_sessions`, run by the periodic loop and by Celery beat) concatenates the
  part's stored batches into one raw trip of media type ``PUSH_MEDIA_TYPE`` without decoding
  them, inserts it as a queued trip and enqueues it; the per-trip worker then assembles it
  (`app.importers.assemble_sensorlogger_push`, order-independent) and validates it like any
  upload, so a session that cannot make a trip (no gyroscope, too short) ends as a rejected
  trip with the reason.
- A batch that arrives after its part was closed opens the next part, which becomes a trip of
  its own (a phone that lost the network for longer than the idle timeout).

The trip id is derived from the device, the sessionId and the part: finalising twice (a crash
between the steps, two finalisers) can only ever make the same trip.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import datetime, timedelta

import orjson

from app.processing.context import ProcessingContext
from app.processing.decode import (
    PUSH_MEDIA_TYPE,
    PUSH_SCHEMA,
    MalformedBodyError,
    gunzip_capped,
    gzip_bytes,
)
from app.processing.jobs import PROCESS_TRIP, Sender, send_quietly
from app.processing.trip_manager import TripManager
from app.settings import Settings
from app.store import Database, utcnow
from app.store import push as store_push
from app.store import trips as store_trips
from app.store.models import PushSessionRow, PushSessionStatus

log = logging.getLogger(__name__)

TRIP_ID_PREFIX = "slpush-"
MAX_SESSION_ID_CHARS = 128
MAX_REPORTED_ID_CHARS = 128
# A session that still lacks a required sensor after this many batches is told so (499): every
# batch carries all the sensors that are on, so a few are enough to be sure.
NOTICE_AFTER_MESSAGES = 3
# Location may need a while for its first fix; it is asked for only after this long.
NOTICE_LOCATION_AFTER_S = 60.0

# push sensor names that provide each required stream (app.importers.sensorlogger_push)
_ACCELERATION = ("totalacceleration", "accelerometeruncalibrated")
_GYROSCOPE = ("gyroscope", "gyroscopeuncalibrated")


@dataclass(frozen=True)
class PushLimits:
    """The settings the push path needs (plain values, built from `Settings` at the edge)."""

    idle_s: float
    max_batch_bytes: int
    max_session_bytes: int

    @classmethod
    def from_settings(cls, settings: Settings) -> PushLimits:
        # A part's raw trip (its batches plus a few bytes) must stay under the trip cap.
        push = settings.push
        return cls(
            idle_s=push.idle_s,
            max_batch_bytes=push.max_batch_bytes,
            max_session_bytes=min(
                push.max_session_bytes, settings.limits.max_decompressed_bytes * 9 // 10
            ),
        )


@dataclass(frozen=True)
class BatchHeader:
    """What the ingest needs of a push body (the samples themselves are not looked at)."""

    message_id: int
    session_id: str
    reported_device_id: str | None
    sensors: frozenset[str]


def parse_batch(body: bytes) -> BatchHeader:
    """Check a push body's envelope; MalformedBodyError (400) says what is wrong."""
    try:
        doc = orjson.loads(body)
    except orjson.JSONDecodeError as exc:
        raise MalformedBodyError(f"body is not valid JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise MalformedBodyError("a push body must be a JSON object")
    mid = doc.get("messageId")
    if not isinstance(mid, int) or isinstance(mid, bool) or not 0 <= mid < 2**63:
        raise MalformedBodyError("'messageId' must be a non-negative integer")
    session_id = doc.get("sessionId")
    if not isinstance(session_id, str) or not session_id.strip():
        raise MalformedBodyError("'sessionId' must be a non-empty string")
    if len(session_id) > MAX_SESSION_ID_CHARS or any(ord(c) < 32 for c in session_id):
        raise MalformedBodyError(
            f"'sessionId' must be at most {MAX_SESSION_ID_CHARS} printable characters"
        )
    payload = doc.get("payload")
    if not isinstance(payload, list):
        raise MalformedBodyError("'payload' must be an array")
    sensors = set()
    for entry in payload:
        if not isinstance(entry, dict) or not isinstance(entry.get("name"), str):
            raise MalformedBodyError("every payload entry must be an object with a 'name'")
        sensors.add(entry["name"].lower())
    reported = doc.get("deviceId")
    reported_id = reported[:MAX_REPORTED_ID_CHARS] if isinstance(reported, str) else None
    return BatchHeader(mid, session_id, reported_id or None, frozenset(sensors))


def push_trip_id(device_id: str, session_id: str, part: int) -> str:
    """The trip a session part becomes: the same for every finalisation of that part."""
    digest = hashlib.sha256(f"{device_id}\x00{session_id}\x00{part}".encode()).hexdigest()
    return TRIP_ID_PREFIX + digest[:24]


def missing_sensors(sensors: Iterable[str], *, with_location: bool) -> list[str]:
    """Sensor Logger's names of the required sensors that the pushed names lack."""
    seen = set(sensors)
    missing = []
    if not seen.intersection(_GYROSCOPE):
        missing.append("Gyroscope")
    has_acc = bool(seen.intersection(_ACCELERATION)) or {"accelerometer", "gravity"} <= seen
    if not has_acc:
        if "accelerometer" not in seen:
            missing.append("Accelerometer")
        if "gravity" not in seen:
            missing.append("Gravity")
    if with_location and "location" not in seen:
        missing.append("Location")
    return missing


def _notice_for(part: PushSessionRow) -> str | None:
    if part.n_messages < NOTICE_AFTER_MESSAGES:
        return None
    span_s = (part.last_seen_at - part.first_seen_at).total_seconds()
    missing = missing_sensors(part.sensors, with_location=span_s >= NOTICE_LOCATION_AFTER_S)
    if not missing:
        return None
    names = missing[0] if len(missing) == 1 else ", ".join(missing[:-1]) + " and " + missing[-1]
    noun = "sensor" if len(missing) == 1 else "sensors"
    return f"roadgrade: enable the {names} {noun}; this recording cannot be used without them"


@dataclass(frozen=True)
class BatchStored:
    trip_id: str  # of the part the batch joined (or, for a duplicate, belongs to)
    duplicate: bool
    notice: str | None  # text to show the user once (HTTP 499), None when all is well
    parts_due_now: int  # parts this batch made due at once (a new session or a full part)


def store_batch(
    db: Database,
    device_id: str,
    body: bytes,
    header: BatchHeader,
    limits: PushLimits,
    now: datetime | None = None,
) -> BatchStored:
    """Store one batch durably (committed on return). Cheap: no sample is decoded."""
    now = now or utcnow()
    body_gzip = gzip_bytes(body)
    sha = hashlib.sha256(body).hexdigest()
    sid, mid = header.session_id, header.message_id
    with db.unit_of_work() as session:
        store_push.lock_device(session, device_id)
        part = store_push.latest_part(session, device_id, sid)
        if store_push.message_exists(session, device_id, sid, mid):
            assert part is not None
            return BatchStored(push_trip_id(device_id, sid, part.part), True, None, 0)
        due = 0
        number: int | None = None  # of a part to open for this batch
        if part is None:
            # A new recording: whatever the device was pushing before is finished.
            due += store_push.end_other_sessions(session, device_id, sid, now, "new_session")
            number = 0
        elif part.status != PushSessionStatus.OPEN:
            number = part.part + 1
        elif part.n_bytes + len(body) > limits.max_session_bytes:
            part.due_at, part.close_reason = now, "size"
            due += 1
            number = part.part + 1
        if number is not None:
            part = store_push.add_part(
                session,
                device_id=device_id,
                session_id=sid,
                part=number,
                reported_device_id=header.reported_device_id,
                now=now,
                due_at=now + timedelta(seconds=limits.idle_s),
            )
        assert part is not None
        store_push.add_message(
            session,
            device_id=device_id,
            session_id=sid,
            message_id=mid,
            part=part.part,
            body_gzip=body_gzip,
            body_sha256=sha,
            n_bytes=len(body),
            now=now,
        )
        part.n_messages += 1
        part.n_bytes += len(body)
        part.sensors = sorted(set(part.sensors) | header.sensors)
        part.last_seen_at = max(part.last_seen_at, now)
        if part.close_reason is None:
            # A part already ended (new session) only takes its stragglers, it is not extended.
            part.due_at = now + timedelta(seconds=limits.idle_s)
        if part.reported_device_id is None:
            part.reported_device_id = header.reported_device_id
        notice = _notice_for(part)
        show = notice is not None and part.notice != notice
        if show:
            part.notice = notice
        trip_id = push_trip_id(device_id, sid, part.part)
    return BatchStored(trip_id, False, notice if show else None, due)


# --- finalisation ----------------------------------------------------------------------------


@dataclass
class FinaliseStats:
    trips_created: int = 0
    parts_closed: int = 0
    skipped: int = 0


@dataclass(frozen=True)
class _RawTrip:
    raw_gzip: bytes
    sha256: str
    size_bytes: int


def _raw_push_trip(trip_id: str, device_id: str, bodies: Iterable[bytes], cap: int) -> _RawTrip:
    """The part's batches as one ``PUSH_SCHEMA`` document, built as a multi-member gzip of the
    stored gzip bodies (never re-compressed); the sha256 is that of the decompressed bytes."""
    head = orjson.dumps({"schema": PUSH_SCHEMA, "trip_id": trip_id, "device_id": device_id})
    prefix = head[:-1] + b',"messages":['
    members = [gzip_bytes(prefix)]
    digest = hashlib.sha256(prefix)
    size = len(prefix)
    comma = gzip_bytes(b",")
    for i, body_gzip in enumerate(bodies):
        raw = gunzip_capped(body_gzip, cap)
        if i:
            members.append(comma)
            digest.update(b",")
            size += 1
        members.append(body_gzip)
        digest.update(raw)
        size += len(raw)
    members.append(gzip_bytes(b"]}"))
    digest.update(b"]}")
    size += 2
    return _RawTrip(b"".join(members), digest.hexdigest(), size)


def finalise_part(ctx: ProcessingContext, part_id: int, now: datetime | None = None) -> str | None:
    """Turn one due part into a queued trip. Returns the new trip's id, or None when the part
    was not due, was taken by another finaliser, or its trip already existed."""
    now = now or utcnow()
    lease_until = now + timedelta(seconds=ctx.config.lease_s)
    with ctx.db.unit_of_work() as session:
        part = store_push.get_part(session, part_id)
        if part is None:
            return None
        store_push.lock_device(session, part.device_id)
        if not store_push.claim_part(session, part_id, now, lease_until):
            return None
        device_id, session_id, number = part.device_id, part.session_id, part.part
        reported = part.reported_device_id

    # Batches are read after the claim's commit: every batch that joined the part committed
    # before it (the device lock), later ones open the next part.
    trip_id = push_trip_id(device_id, session_id, number)
    cap = ctx.config.trip_limits.max_decompressed_bytes
    with ctx.db.unit_of_work(write=False) as session:
        part = store_push.get_part(session, part_id)
        assert part is not None
        raw = _raw_push_trip(trip_id, device_id, store_push.part_bodies(session, part), cap)

    done = utcnow()
    with ctx.db.unit_of_work() as session:
        store_push.lock_device(session, device_id)
        exists = store_trips.get(session, trip_id) is not None
        if not store_push.close_part(session, part_id, lease_until, trip_id, done):
            return None
        if exists:
            return None
        TripManager.enqueue_new(
            session,
            trip_id=trip_id,
            device_id=device_id,
            reported_device_id=(reported or device_id)[:MAX_REPORTED_ID_CHARS],
            vehicle_id=None,
            content_type=PUSH_MEDIA_TYPE,
            raw_gzip=raw.raw_gzip,
            raw_sha256=raw.sha256,
            raw_size_bytes=raw.size_bytes,
            now=done,
        )
    return trip_id


def finalise_push_sessions(
    ctx: ProcessingContext, queue: Sender, *, limit: int = 100, now: datetime | None = None
) -> FinaliseStats:
    """Finalise every due part (at most `limit` per run) and enqueue the trips made."""
    now = now or utcnow()
    stats = FinaliseStats()
    with ctx.db.unit_of_work(write=False) as session:
        part_ids = store_push.due_part_ids(session, now, limit)
    for part_id in part_ids:
        trip_id = finalise_part(ctx, part_id, now)
        if trip_id is None:
            stats.skipped += 1
            continue
        stats.parts_closed += 1
        stats.trips_created += 1
        send_quietly(queue, PROCESS_TRIP, trip_id=trip_id)
    if stats.trips_created:
        log.info("push finaliser: %d session parts became trips", stats.trips_created)
    return stats
