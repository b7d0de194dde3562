"""Request dependencies: the session of the request, the settings, who is calling."""

from __future__ import annotations

import hmac
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from fastapi import Depends, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.routing import APIRoute
from sqlalchemy.orm import Session

from app.api.errors import ForbiddenError, UnauthorizedError
from app.api.ratelimit import RateLimiter
from app.processing.context import ProcessingContext
from app.processing.queue import TaskQueue
from app.settings import Settings
from app.store import Database
from app.store import devices as store_devices
from app.store.async_reads import PublishedReads

# The dependencies that only read app.state are coroutines: FastAPI runs a plain function
# dependency in the thread pool, a hop that costs more than the read itself.


def settings_of(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


def database_of(request: Request) -> Database:
    db: Database = request.app.state.db
    return db


async def get_settings(request: Request) -> Settings:
    return settings_of(request)


async def get_database(request: Request) -> Database:
    return database_of(request)


async def get_queue(request: Request) -> TaskQueue:
    queue: TaskQueue = request.app.state.queue
    return queue


def get_ratelimiter(request: Request) -> RateLimiter:
    limiter: RateLimiter = request.app.state.ratelimiter
    return limiter


def reads_of(request: Request) -> PublishedReads:
    reads: PublishedReads = request.app.state.reads
    return reads


async def get_context(request: Request) -> ProcessingContext:
    ctx: ProcessingContext = request.app.state.ctx
    return ctx


def get_db(request: Request) -> Iterator[Session]:
    """One session per request. Handlers that write commit it themselves (then enqueue);
    anything left uncommitted is rolled back, and the session is always closed."""
    session = database_of(request).session(write=request.method not in ("GET", "HEAD"))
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
    if _is_operator(token, settings_of(request).api.operator_tokens):
        return Principal("operator")
    # A short session of its own: an upload must not hold a transaction while it streams.
    with database_of(request).unit_of_work(write=False) as session:
        device = store_devices.find_by_token(session, token)
        device_id = None if device is None else device.device_id
    if device_id is None:
        raise UnauthorizedError("unknown or revoked token")
    return Principal("device", device_id)


def _limit_device(request: Request, principal: Principal) -> None:
    if principal.kind == "device":
        assert principal.device_id is not None
        limiter = get_ratelimiter(request)
        limiter.check(limiter.requests, principal.device_id)


def require_device(
    request: Request, principal: Annotated[Principal, Depends(get_principal)]
) -> Principal:
    if principal.kind != "device":
        raise ForbiddenError("this endpoint needs a device token")
    _limit_device(request, principal)
    return principal


def require_device_or_operator(
    request: Request, principal: Annotated[Principal, Depends(get_principal)]
) -> Principal:
    """Anyone authenticated; devices are rate-limited (operators never are)."""
    _limit_device(request, principal)
    return principal


def require_uploading_device(
    request: Request, principal: Annotated[Principal, Depends(require_device)]
) -> Principal:
    """A device within its request limit and its (lower) upload limit."""
    assert principal.device_id is not None
    limiter = get_ratelimiter(request)
    limiter.check(limiter.uploads, principal.device_id)
    return principal


async def limit_public(request: Request) -> None:
    """The per-address limit of public reads (off unless ROADGRADE_RATE_LIMIT_PUBLIC_PER_MIN is
    set; behind a proxy, run uvicorn with --proxy-headers so that the address is the client's).

    Off, it costs nothing; on, the check (possibly a Redis round trip) runs in the thread pool.
    """
    limiter = get_ratelimiter(request)
    if limiter.public.enabled:
        address = request.client.host if request.client else "unknown"
        await run_in_threadpool(limiter.check, limiter.public, address)


def require_operator(principal: Annotated[Principal, Depends(get_principal)]) -> Principal:
    if principal.kind != "operator":
        raise ForbiddenError("this endpoint needs an operator token")
    return principal


def _dependency_calls(dependant: Any) -> Iterator[Any]:
    for dep in dependant.dependencies:
        yield dep.call
        yield from _dependency_calls(dep)


def document_dependency_responses(routes: Iterable[Any]) -> None:
    """Add to each route's OpenAPI responses the statuses its auth and rate-limit dependencies
    can answer with (401, 403, 429), and the 400 of a JSON body that does not parse, so that
    the schema lists every status a client can get."""
    auth = {401: {"description": "Missing, unknown or revoked bearer token"}}
    kind = {403: {"description": "A token of the wrong kind for this endpoint"}}
    limited = {429: {"description": "Rate limit exceeded; retry after Retry-After seconds"}}
    causes: dict[Any, dict[int, dict[str, str]]] = {
        get_principal: auth,
        require_device: {**kind, **limited},
        require_operator: kind,
        require_device_or_operator: limited,
        limit_public: limited,
    }
    for route in routes:
        inner = getattr(route, "original_router", None)
        if inner is not None:  # an included router (FastAPI keeps them as branches)
            document_dependency_responses(inner.routes)
            continue
        if not isinstance(route, APIRoute):
            continue
        if route.body_field is not None:
            route.responses.setdefault(400, {"description": "The body is not valid JSON"})
        for call in set(_dependency_calls(route.dependant)):
            for status, doc in causes.get(call, {}).items():
                route.responses.setdefault(status, doc)


PrincipalDep = Annotated[Principal, Depends(get_principal)]
DeviceDep = Annotated[Principal, Depends(require_device)]
DeviceOrOperatorDep = Annotated[Principal, Depends(require_device_or_operator)]
UploadDeviceDep = Annotated[Principal, Depends(require_uploading_device)]
OperatorDep = Annotated[Principal, Depends(require_operator)]
