"""The FastAPI application factory. `uvicorn --factory app.api.main:create_app` reads the
settings from the environment; `roadgrade serve` passes its own."""

from __future__ import annotations

import gc
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from anyio import to_thread
from fastapi import Depends, FastAPI

from app.api import errors
from app.api.deps import document_dependency_responses, limit_public
from app.api.ratelimit import RateLimiter
from app.api.routers import admin, exports, health, ingest, map, ogc, segments, trips
from app.processing.context import ProcessingContext
from app.processing.queue import CeleryTaskQueue, InProcessWorker, NullQueue, TaskQueue
from app.settings import Settings
from app.store.async_reads import PublishedReads

log = logging.getLogger("app.api")

DESCRIPTION = """
Road grade from crowd-sourced smartphone traces.

* Devices upload trips (`POST /v1/trips`, device token) and read their status.
* Anyone reads the published grade profiles (`/v1/segments`, `/v1/grade`).
* GIS clients read the same as OGC API - Features (`/ogc/`), web maps as vector tiles
  (`/v1/tiles.json`, `/v1/style.json`).
* Operators register devices, import road networks and start aggregations (`/v1/admin/...`).

Authenticate with `Authorization: Bearer <token>`.
"""


def build_queue(settings: Settings, ctx: ProcessingContext) -> TaskQueue:
    mode = settings.worker.resolved_mode
    if mode == "celery":
        return CeleryTaskQueue.from_settings(settings.worker)
    if mode == "inprocess":
        return InProcessWorker(ctx, settings.schedule, threads=settings.worker.inprocess_threads)
    return NullQueue()


# Documented on the public router, whose per-address limit is an include-level dependency
# (the route-level ones are documented by document_dependency_responses).
RATE_LIMITED: dict[int | str, dict[str, object]] = {
    429: {"description": "Rate limit exceeded; retry after the Retry-After header's seconds"}
}
DATABASE_UNAVAILABLE: dict[int | str, dict[str, object]] = {
    503: {"description": "The database is unreachable or the transaction was interrupted; retry"}
}


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings if settings is not None else Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        ctx = ProcessingContext.from_settings(settings)
        db = ctx.db
        queue = build_queue(settings, ctx)
        app.state.settings = settings
        app.state.db = db
        app.state.ctx = ctx
        app.state.queue = queue
        app.state.ratelimiter = RateLimiter.from_settings(settings)
        app.state.reads = PublishedReads(db)
        await app.state.reads.open(
            max_size=settings.store.read_pool_size,
            statement_cache_size=settings.store.read_statement_cache,
            memo_bytes=int(settings.store.read_memo_mb * 1e6),
            memo_ttl_s=settings.store.read_memo_ttl_s,
            memo_stale_s=settings.store.read_memo_stale_s,
        )
        # the thread pool that runs the synchronous handlers: more threads than cores only
        # contend for the GIL once the database answers in a millisecond
        to_thread.current_default_thread_limiter().total_tokens = settings.api.api_threads
        queue.start()
        # Everything built so far (routes, models, settings, engines) lives as long as the
        # process: out of the collector's generations, a full collection no longer walks it,
        # which shortens the pauses that make a busy process's slowest answers.
        gc.freeze()
        log.info(
            "roadgrade API up: database %s, worker %s", db.dialect, settings.worker.resolved_mode
        )
        try:
            yield
        finally:
            queue.stop()
            await app.state.reads.close()
            app.state.ratelimiter.close()
            db.dispose()

    app = FastAPI(
        title="roadgrade",
        version="0.1.0",
        description=DESCRIPTION,
        lifespan=lifespan,
        responses=DATABASE_UNAVAILABLE,
    )
    errors.install(app)
    # The public routes' per-address limit is a dependency only when it is on: solving even a
    # dependency that does nothing costs ~9 % of a segment read. Their 429 is documented
    # either way (the OpenAPI document does not depend on the settings).
    public = [Depends(limit_public)] if settings.rate_limits.public_per_min > 0 else []
    app.include_router(trips.router)
    app.include_router(segments.router, dependencies=public, responses=RATE_LIMITED)
    app.include_router(admin.router)
    app.include_router(health.router)
    app.include_router(ingest.router)
    app.include_router(ingest.admin_router)
    app.include_router(exports.router, dependencies=public, responses=RATE_LIMITED)
    app.include_router(ogc.router, dependencies=public, responses=RATE_LIMITED)
    app.include_router(map.router, dependencies=public, responses=RATE_LIMITED)
    document_dependency_responses(app.routes)
    return app
