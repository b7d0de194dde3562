"""The public reads of published features for coroutine handlers.

On PostgreSQL the two hot reads (one segment, a bbox page) run over an asyncpg pool: the same
Core statements as `app.store.features` (compiled once for asyncpg's `$n` parameters and
prepared by the server once per connection), answered on the event loop with no thread-pool
hop, no SQLAlchemy execution and no ORM. Elsewhere (SQLite, the embedded default) the same
reads run over SQLAlchemy in a worker thread. Both give the same `FeatureBytes`, byte for
byte; a row whose cached body is missing or stale is serialised from its columns in a worker
thread (`features._complete`), as the synchronous read does.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import anyio.to_thread
from sqlalchemy import make_url

from app.store import features
from app.store.bbox import BBox
from app.store.db import Database

# Longest wait for a new connection to the server (s); then the read is a 503 "retry".
CONNECT_TIMEOUT_S = 10.0


class DatabaseUnavailableError(Exception):
    """The database did not answer a read (connection refused or lost, pool exhausted)."""


@dataclass(frozen=True)
class _Compiled:
    sql: str  # with $n parameters
    names: tuple[str, ...]  # the bound name of each $n
    literals: dict[str, Any]  # the values the statement binds itself (e.g. the SRID)

    def arguments(self, values: dict[str, Any]) -> list[Any]:
        return [values[n] if n in values else self.literals[n] for n in self.names]


@functools.cache
def _compiled(kind: str, with_profile: bool, paged: bool = False) -> _Compiled:
    """A read statement compiled for asyncpg."""
    from sqlalchemy.dialects.postgresql import asyncpg as asyncpg_dialect

    if kind == "one":
        stmt = features.one_statement(with_profile)
    elif kind == "joined":
        stmt = features.joined_page_statement(with_profile, paged)
    else:
        stmt = features.page_statement(with_profile, True, paged)
    compiled = stmt.compile(dialect=asyncpg_dialect.dialect())
    literals = {k: v for k, v in compiled.params.items() if v is not None}
    return _Compiled(compiled.string, tuple(compiled.positiontup or ()), literals)


def asyncpg_dsn(url: str) -> str:
    """The libpq-style DSN asyncpg takes for a SQLAlchemy PostgreSQL URL."""
    u = make_url(url)
    return u.set(drivername="postgresql").render_as_string(hide_password=False)


def _unavailable(exc: Exception) -> DatabaseUnavailableError | None:
    """A DatabaseUnavailableError for what an unreachable server, a lost connection or a
    terminated backend raises under asyncpg; None for any other exception."""
    import asyncpg

    if isinstance(exc, (asyncpg.PostgresConnectionError, asyncpg.InterfaceError)):
        return DatabaseUnavailableError(str(exc))
    if isinstance(exc, (TimeoutError, OSError)):
        return DatabaseUnavailableError(f"{type(exc).__name__}: {exc}")
    if isinstance(exc, asyncpg.PostgresError):
        # a backend terminated by the administrator, a server shutting down
        sqlstate = getattr(exc, "sqlstate", None) or ""
        if sqlstate.startswith(("08", "57")):
            return DatabaseUnavailableError(str(exc))
    return None


@contextmanager
def _mapped_errors() -> Iterator[None]:
    """Raise `_unavailable`'s DatabaseUnavailableError for a database that did not answer."""
    try:
        yield
    except Exception as exc:
        unavailable = _unavailable(exc)
        if unavailable is None:
            raise
        raise unavailable from exc


async def _keep_session(_conn: Any) -> None:
    """The pool's reset on release: nothing to send. These connections only ever run the
    read statements above (no SET, LISTEN, advisory lock or cursor to undo), and asyncpg
    rolls back an open transaction itself before calling this; its default reset would be a
    second round trip (`RESET ALL`, `UNLISTEN *`, ...) per read."""


class PublishedReads:
    """One segment's Feature and a bbox page of Features, for coroutine handlers.

    `open()` makes the asyncpg pool (PostgreSQL only, `max_size` connections, none opened
    before the first read); without it, or on SQLite, the reads run in a worker thread.
    """

    def __init__(self, db: Database) -> None:
        self.db = db
        self._pool: Any = None

    @property
    def on_event_loop(self) -> bool:
        """True when the reads run over asyncpg (no worker thread)."""
        return self._pool is not None

    async def open(self, *, max_size: int, statement_cache_size: int = 100) -> None:
        if not self.db.is_postgresql or self._pool is not None:
            return
        import asyncpg

        self._pool = await asyncpg.create_pool(
            asyncpg_dsn(self.db.url),
            min_size=0,
            max_size=max_size,
            statement_cache_size=statement_cache_size,
            reset=_keep_session,
            timeout=CONNECT_TIMEOUT_S,
        )

    async def close(self) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            await pool.close()

    async def _fetch(self, statement: _Compiled, values: dict[str, Any]) -> list[tuple[Any, ...]]:
        # no timeout per acquire (a timer per read): a busy pool frees a connection within a
        # read's time; connecting is bounded by the pool's connect timeout
        with _mapped_errors():
            records = await self._pool.fetch(statement.sql, *statement.arguments(values))
        return [tuple(r) for r in records]

    async def _fetch_one(
        self, statement: _Compiled, values: dict[str, Any]
    ) -> tuple[Any, ...] | None:
        with _mapped_errors():
            record = await self._pool.fetchrow(statement.sql, *statement.arguments(values))
        return None if record is None else tuple(record)

    async def _complete(
        self, rows: list[tuple[Any, ...]], with_profile: bool
    ) -> list[features.FeatureBytes]:
        if all(r[1] is not None for r in rows):
            return [features.FeatureBytes(r[0], bytes(r[1]), r[2]) for r in rows]

        def complete() -> list[features.FeatureBytes]:
            with self.db.reading() as session:
                return features.complete_rows(session, rows, with_profile)

        return await anyio.to_thread.run_sync(complete)

    async def feature(
        self, segment_id: str, *, min_devices: int, with_profile: bool = True
    ) -> features.FeatureBytes | None:
        """As `features.published_feature`."""
        if self._pool is None:

            def read() -> features.FeatureBytes | None:
                with self.db.reading() as session:
                    return features.published_feature(
                        session, segment_id, min_devices=min_devices, with_profile=with_profile
                    )

            return await anyio.to_thread.run_sync(read)
        row = await self._fetch_one(
            _compiled("one", with_profile), {"segment_id": segment_id, "min_devices": min_devices}
        )
        if row is None:
            return None
        if row[1] is not None:
            return features.FeatureBytes(row[0], row[1], row[2])
        found = await self._complete([row], with_profile)
        return found[0] if found else None

    async def page(
        self,
        bbox: BBox,
        *,
        min_devices: int,
        after: str | None,
        limit: int,
        with_profile: bool,
    ) -> features.JoinedPage:
        """`features.published_features_in_bbox`'s page, joined (`features.JoinedPage`).

        Over asyncpg the server joins the page (`features.joined_page_statement`: one value
        to send and decode instead of a row per Feature); a page with a body missing from the
        cache is read again row by row and completed from the columns.
        """
        if self._pool is None:

            def read() -> features.JoinedPage:
                with self.db.reading() as session:
                    items, next_cursor = features.published_features_in_bbox(
                        session,
                        bbox,
                        min_devices=min_devices,
                        after=after,
                        limit=limit,
                        with_profile=with_profile,
                    )
                return features.JoinedPage.of(items, next_cursor)

            return await anyio.to_thread.run_sync(read)
        paged = after is not None
        values = features.bbox_parameters(bbox, min_devices, after, limit)
        values["page_size"] = limit
        [(n_rows, n_missing, last_id, bodies, etags)] = await self._fetch(
            _compiled("joined", with_profile, paged), values
        )
        next_cursor = last_id if n_rows > limit else None
        if not n_missing:
            return features.JoinedPage(bodies or b"", etags or "", min(n_rows, limit), next_cursor)
        rows = await self._fetch(_compiled("page", with_profile, paged), values)
        rows, next_cursor = features.split_page(rows, limit)
        return features.JoinedPage.of(await self._complete(rows, with_profile), next_cursor)
