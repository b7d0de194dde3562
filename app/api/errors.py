"""The one place where exceptions become HTTP status codes.

Error bodies are ``{"detail": ...}`` as FastAPI's own; they never carry a traceback. An
unexpected exception is logged and answered with a generic 500.
"""

from __future__ import annotations

import logging
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass
from typing import Any

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from sqlalchemy.exc import OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeoutError
from starlette.routing import Match

from app.processing.aggregation import UnknownSegmentsError
from app.processing.decode import BodyTooLargeError, MalformedBodyError, UnsupportedBodyError
from app.processing.uploads import TripConflictError
from app.store.async_reads import DatabaseUnavailableError
from app.store.tiles import InvalidTileError
from app.trips import TripError

log = logging.getLogger("app.api")


class ApiError(Exception):
    status_code = 400

    def __init__(self, detail: Any, headers: dict[str, str] | None = None) -> None:
        super().__init__(str(detail))
        self.detail = detail
        self.headers = headers


class BadRequestError(ApiError):
    status_code = 400


class UnauthorizedError(ApiError):
    status_code = 401

    def __init__(self, detail: str = "missing or invalid bearer token") -> None:
        super().__init__(detail, {"WWW-Authenticate": "Bearer"})


class ForbiddenError(ApiError):
    status_code = 403


class NotFoundError(ApiError):
    status_code = 404


class ConflictError(ApiError):
    status_code = 409


class ServiceUnavailableError(ApiError):
    status_code = 503


class InvalidParameterError(ApiError):
    """A parameter FastAPI's own validation cannot check (bbox, cursor): 422 in its format."""

    status_code = 422

    def __init__(self, loc: list[str | int], msg: str, type_: str = "value_error") -> None:
        super().__init__([{"loc": loc, "msg": msg, "type": type_}])


def trip_error_detail(exc: TripError) -> list[dict[str, Any]]:
    path: list[str | int] = ["body"]
    if exc.field not in ("body", ""):
        path.extend(exc.field.split("."))
    return [{"loc": path, "msg": exc.message, "type": "trip_invalid"}]


@dataclass(frozen=True)
class Mapped:
    """How an exception of the layers below is answered: status, body detail, headers."""

    status: int
    detail: Callable[[Any], Any] = str
    headers: dict[str, str] | None = None


def _invalid(loc: list[str | int], type_: str) -> Callable[[Exception], list[dict[str, Any]]]:
    return lambda exc: [{"loc": loc, "msg": str(exc), "type": type_}]


# A lost connection, a killed backend, a deadlock victim or an exhausted pool: the unit of work
# was rolled back, nothing partial is stored, and the same request can be retried.
DATABASE_UNAVAILABLE = Mapped(
    503, lambda _: "database unavailable; retry the request", {"Retry-After": "1"}
)


def exception_statuses() -> dict[type[Exception], Mapped]:
    """The one table from exceptions to answers (subclasses answer as their base)."""
    from app.roads import RoadsError

    return {
        BodyTooLargeError: Mapped(413, headers={"Connection": "close"}),
        UnsupportedBodyError: Mapped(415),
        MalformedBodyError: Mapped(400),
        InvalidTileError: Mapped(400),
        TripConflictError: Mapped(409),
        TripError: Mapped(422, trip_error_detail),
        RoadsError: Mapped(422, _invalid(["body"], "roads_invalid")),
        UnknownSegmentsError: Mapped(422, _invalid(["body", "segment_ids"], "value_error")),
        OperationalError: DATABASE_UNAVAILABLE,
        DatabaseUnavailableError: DATABASE_UNAVAILABLE,
        PoolTimeoutError: DATABASE_UNAVAILABLE,
    }


def _json(status: int, detail: Any, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse(status_code=status, content={"detail": detail}, headers=headers)


def _all_routes(routes: list[Any]) -> Iterator[Any]:
    for route in routes:
        inner = getattr(route, "original_router", None)
        yield from _all_routes(inner.routes) if inner is not None else (route,)


async def _method_not_allowed(request: Request, exc: Exception) -> JSONResponse:
    # Starlette's 405 lists the methods of the first route matching the path only; a path
    # served by several routes (GET and DELETE /v1/trips/{id}) must list them all.
    allowed: set[str] = set()
    for route in _all_routes(request.app.routes):
        match, _ = route.matches(request.scope)
        if match != Match.NONE:
            allowed |= set(getattr(route, "methods", None) or ())
    return JSONResponse(
        status_code=405,
        content={"detail": "Method Not Allowed"},
        headers={"Allow": ", ".join(sorted(allowed))},
    )


def _handler(mapped: Mapped) -> Callable[[Request, Exception], Awaitable[JSONResponse]]:
    async def handle(_: Request, exc: Exception) -> JSONResponse:
        if mapped.status >= 500:
            log.warning("%s: %s", type(exc).__name__, exc)
        return _json(mapped.status, mapped.detail(exc), mapped.headers)

    return handle


async def _api_error(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ApiError)
    return _json(exc.status_code, exc.detail, exc.headers)


async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
    log.exception("unhandled error on %s %s", request.method, request.url.path)
    return _json(500, "internal server error")


def install(app: FastAPI) -> None:
    app.add_exception_handler(ApiError, _api_error)
    for kind, mapped in exception_statuses().items():
        app.add_exception_handler(kind, _handler(mapped))
    app.add_exception_handler(Exception, _unexpected)
    app.add_exception_handler(405, _method_not_allowed)
