"""Liveness and readiness."""

from __future__ import annotations

from fastapi import APIRouter
from sqlalchemy import text
from sqlalchemy.exc import SQLAlchemyError

from app.api.deps import SessionDep
from app.api.errors import ServiceUnavailableError
from app.version import ALGORITHM_VERSION

router = APIRouter(tags=["health"])


@router.get("/healthz")
def healthz(session: SessionDep) -> dict[str, str]:
    """200 when the database answers (used by the compose healthcheck)."""
    try:
        session.execute(text("SELECT 1"))
    except SQLAlchemyError:
        raise ServiceUnavailableError("database unavailable") from None
    return {"status": "ok", "algorithm_version": ALGORITHM_VERSION}
