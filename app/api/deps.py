"""Request dependencies: the session of the request, the settings, who is calling."""

from __future__ import annotations

import hmac
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated, Literal

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from app.api.errors import ForbiddenError, UnauthorizedError
from app.processing.context import ProcessingContext
from app.processing.queue import TaskQueue
from app.settings import Settings
from app.store import Database
from app.store import devices as store_devices


def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


def get_database(request: Request) -> Database:
    db: Database = request.app.state.db
    return db


def get_queue(request: Request) -> TaskQueue:
    queue: TaskQueue = request.app.state.queue
    return queue


def get_context(request: Request) -> ProcessingContext:
    ctx: ProcessingContext = request.app.state.ctx
    return ctx


def get_db(request: Request) -> Iterator[Session]:
    """One session per request. Handlers that write commit it themselves (then enqueue);
    anything left uncommitted is rolled back, and the session is always closed."""
    session = get_database(request).session(write=request.method not in ("GET", "HEAD"))
    try:
        yield session
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


SessionDep = Annotated[Session, Depends(get_db)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
DatabaseDep = Annotated[Database, Depends(get_database)]
QueueDep = Annotated[TaskQueue, Depends(get_queue)]
ContextDep = Annotated[ProcessingContext, Depends(get_context)]


@dataclass(frozen=True)
class Principal:
    kind: Literal["device", "operator"]
    device_id: str | None = None


def _bearer_token(request: Request) -> str:
    header = request.headers.get("authorization")
    if not header:
        raise UnauthorizedError("missing bearer token")
    scheme, _, token = header.partition(" ")
    token = token.strip()
    if scheme.lower() != "bearer" or not token:
        raise UnauthorizedError("the Authorization header must be 'Bearer <token>'")
    return token


def _is_operator(token: str, operator_tokens: list[str]) -> bool:
    # Compare against every configured token so the time taken does not tell which matched.
    match = False
    for candidate in operator_tokens:
        match |= hmac.compare_digest(token.encode("utf-8"), candidate.encode("utf-8"))
    return match


def get_principal(request: Request) -> Principal:
    token = _bearer_token(request)
    if _is_operator(token, get_settings(request).operator_tokens):
        return Principal("operator")
    # A short session of its own: an upload must not hold a transaction while it streams.
    with get_database(request).unit_of_work(write=False) as session:
        device = store_devices.find_by_token(session, token)
        device_id = None if device is None else device.device_id
    if device_id is None:
        raise UnauthorizedError("unknown or revoked token")
    return Principal("device", device_id)


def require_device(principal: Annotated[Principal, Depends(get_principal)]) -> Principal:
    if principal.kind != "device":
        raise ForbiddenError("this endpoint needs a device token")
    return principal


def require_operator(principal: Annotated[Principal, Depends(get_principal)]) -> Principal:
    if principal.kind != "operator":
        raise ForbiddenError("this endpoint needs an operator token")
    return principal


PrincipalDep = Annotated[Principal, Depends(get_principal)]
DeviceDep = Annotated[Principal, Depends(require_device)]
OperatorDep = Annotated[Principal, Depends(require_operator)]
