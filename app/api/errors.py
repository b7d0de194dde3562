"""The one place where exceptions become HTTP status codes.

Error bodies are ``{"detail": ...}`` as FastAPI's own; they never carry a traceback. An
unexpected exception is logged and answered with a generic 500.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from typing import Any

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from sqlalchemy.exc import OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeoutError
from starlette.routing import Match

from app.processing.decode import BodyTooLargeError, MalformedBodyError, UnsupportedBodyError
from app.processing.uploads import TripConflictError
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


async def _database_unavailable(_: Request, exc: Exception) -> JSONResponse:
    # A lost connection, a killed backend, a deadlock victim or an exhausted pool: the unit of
    # work was rolled back, nothing partial is stored, and the same request can be retried.
    log.warning("database unavailable: %s", exc)
    return JSONResponse(
        status_code=503,
        content={"detail": "database unavailable; retry the request"},
        headers={"Retry-After": "1"},
    )


def install(app: FastAPI) -> None:
    from app.roads import RoadsError

    @app.exception_handler(ApiError)
    async def _api_error(_: Request, exc: ApiError) -> JSONResponse:
        return _json(exc.status_code, exc.detail, exc.headers)

    @app.exception_handler(BodyTooLargeError)
    async def _too_large(_: Request, exc: BodyTooLargeError) -> JSONResponse:
        return _json(413, str(exc), {"Connection": "close"})

    @app.exception_handler(UnsupportedBodyError)
    async def _unsupported(_: Request, exc: UnsupportedBodyError) -> JSONResponse:
        return _json(415, str(exc))

    @app.exception_handler(MalformedBodyError)
    async def _malformed(_: Request, exc: MalformedBodyError) -> JSONResponse:
        return _json(400, str(exc))

    @app.exception_handler(TripError)
    async def _trip_invalid(_: Request, exc: TripError) -> JSONResponse:
        return _json(422, trip_error_detail(exc))

    @app.exception_handler(TripConflictError)
    async def _conflict(_: Request, exc: TripConflictError) -> JSONResponse:
        return _json(409, str(exc))

    @app.exception_handler(RoadsError)
    async def _roads_invalid(_: Request, exc: RoadsError) -> JSONResponse:
        return _json(422, [{"loc": ["body"], "msg": str(exc), "type": "roads_invalid"}])

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return _json(500, "internal server error")

    # a lost connection, a killed backend, an exhausted pool: 503 and the client retries
    app.add_exception_handler(OperationalError, _database_unavailable)
    app.add_exception_handler(PoolTimeoutError, _database_unavailable)
    app.add_exception_handler(405, _method_not_allowed)
