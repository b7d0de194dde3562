"""Accepting an upload: store the raw trip durably, idempotently, before answering 202."""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy.exc import IntegrityError

from app.processing.decode import DecodedUpload
from app.processing.trip_manager import TripManager
from app.store import Database, TripStatus, utcnow
from app.store import trips as store_trips
from app.store.models import TripRow


class TripConflictError(Exception):
    """The trip_id exists with other content, or belongs to another device."""


@dataclass(frozen=True)
class Accepted:
    trip_id: str
    status: str
    created: bool  # False for an identical re-upload (nothing new stored, nothing enqueued)


def _existing(row: TripRow, device_id: str, sha256: str) -> Accepted:
    if row.device_id != device_id or row.raw_sha256 != sha256:
        raise TripConflictError(
            f"trip {row.trip_id!r} was already uploaded with different content; "
            "use a new trip_id for a new recording"
        )
    return Accepted(row.trip_id, row.status, created=False)


def accept_trip(db: Database, device_id: str, upload: DecodedUpload, raw_gzip: bytes) -> Accepted:
    """Insert the trip (queued) and commit; an identical re-upload returns the stored state."""
    trip = upload.trip
    now = utcnow()
    try:
        with db.unit_of_work() as session:
            row = store_trips.get(session, trip.trip_id)
            if row is not None:
                return _existing(row, device_id, upload.sha256)
            TripManager.enqueue_new(
                session,
                trip_id=trip.trip_id,
                device_id=device_id,
                reported_device_id=trip.device_id,
                vehicle_id=trip.vehicle_id,
                content_type=upload.media_type,
                raw_gzip=raw_gzip,
                raw_sha256=upload.sha256,
                raw_size_bytes=len(upload.body),
                now=now,
            )
    except IntegrityError:
        # A concurrent upload of the same trip_id won the insert: answer as a re-upload.
        with db.unit_of_work(write=False) as session:
            row = store_trips.get(session, trip.trip_id)
            if row is None:
                raise
            return _existing(row, device_id, upload.sha256)
    return Accepted(trip.trip_id, TripStatus.QUEUED, created=True)
