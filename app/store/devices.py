"""Registered devices and their bearer tokens (stored as sha256 hex, never in clear)."""

from __future__ import annotations

import hashlib
import hmac
import secrets
from datetime import datetime

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.store.models import Device


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def create_device(session: Session, label: str, now: datetime) -> tuple[Device, str]:
    """Add a device; returns it with its token (the only time the token exists in clear)."""
    token = secrets.token_urlsafe(32)
    device = Device(
        device_id="dev_" + secrets.token_hex(8),
        label=label,
        token_hash=hash_token(token),
        created_at=now,
        revoked_at=None,
    )
    session.add(device)
    session.flush()
    return device, token


def find_by_token(session: Session, token: str) -> Device | None:
    """The active (not revoked) device holding `token`, or None."""
    digest = hash_token(token)
    device = session.scalars(select(Device).where(Device.token_hash == digest)).one_or_none()
    # The index lookup already matched; the constant-time comparison keeps the check honest
    # should the lookup ever become a prefix or case-insensitive match.
    if device is None or not hmac.compare_digest(device.token_hash, digest):
        return None
    if device.revoked_at is not None:
        return None
    return device


def get(session: Session, device_id: str) -> Device | None:
    return session.get(Device, device_id)


def list_devices(session: Session) -> list[Device]:
    return list(session.scalars(select(Device).order_by(Device.created_at, Device.device_id)))


def revoke(session: Session, device_id: str, now: datetime) -> Device | None:
    device = session.get(Device, device_id)
    if device is None:
        return None
    if device.revoked_at is None:
        device.revoked_at = now
        session.flush()
    return device
