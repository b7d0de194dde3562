"""Liveness and readiness."""

from __future__ import annotations

from fastapi import APIRouter

from app.api.deps import SessionDep
from app.api.errors import ServiceUnavailableError
from app.store.db import ping
from app.version import ALGORITHM_VERSION

router = APIRouter(tags=["health"])


@router.get("/healthz")
def healthz(session: SessionDep) -> dict[str, str]:
    """200 when the database answers (used by the compose healthcheck)."""
    if not ping(session):
        raise ServiceUnavailableError("database unavailable")
    return {"status": "ok", "algorithm_version": ALGORITHM_VERSION}
