"""The public reads of published features for coroutine handlers.

On PostgreSQL the two hot reads (one segment, a bbox page) run over an asyncpg pool: the same
Core statements as `app.store.features` (compiled once for asyncpg's `$n` parameters and
prepared by the server once per connection), answered on the event loop with no thread-pool
hop, no SQLAlchemy execution and no ORM. Elsewhere (SQLite, the embedded default) the same
reads run over SQLAlchemy in a worker thread. Both give the same `FeatureBytes`, byte for
byte; a row whose cached body is missing or stale is serialised from its columns in a worker
thread (`features._complete`), as the synchronous read does.

On PostgreSQL the answers are also kept in the process (`app.store.memo.ReadMemo`) for as
long as a dedicated connection `LISTEN`s on `CHANNEL`: triggers (migration 0008) notify it of
every statement that changes what the reads return, and the memo drops what it concerns. While
that connection is down (lost, not yet connected, or failing its heartbeat) the memo is empty
and every read goes to the database.
"""

from __future__ import annotations

import asyncio
import functools
import logging
from collections.abc import Callable, Coroutine, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from typing import Any, TypeVar

import anyio.to_thread
from sqlalchemy import make_url

from app.store import features
from app.store.bbox import BBox
from app.store.db import Database
from app.store.memo import ReadMemo

log = logging.getLogger(__name__)
T = TypeVar("T")

# Longest wait for a new connection to the server (s); then the read is a 503 "retry".
CONNECT_TIMEOUT_S = 10.0
# The channel the published-read triggers notify (migration 0008): a JSON array of the
# segment ids a statement changed, or "*" for anything.
CHANNEL = "roadgrade_published"
# The listener proves its connection alive this often (s); a connection that does not answer
# within the same time is dropped (and the memo with it).
HEARTBEAT_S = 5.0
# How the listener's session shows in pg_stat_activity.
LISTENER_APPLICATION_NAME = "roadgrade-read-memo"
# Waits between attempts to connect the listener again (s): doubling up to the last.
RECONNECT_S = (0.5, 30.0)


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


class _Listener:
    """The connection that LISTENs on `CHANNEL` and feeds the memo's invalidations; it
    reconnects on its own, and the memo serves nothing while it is not listening."""

    def __init__(self, dsn: str, memo: ReadMemo) -> None:
        self.dsn = dsn
        self.memo = memo
        self.first_attempt = asyncio.Event()
        self._task: asyncio.Task[None] | None = None

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._run(), name="read-memo-listen")

    async def stop(self) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with suppress(asyncio.CancelledError):
                await task
        self.memo.stop_listening()

    def _notified(self, _conn: Any, _pid: int, _channel: str, payload: str) -> None:
        if payload == "*":
            self.memo.invalidate_all()
            return
        try:
            import orjson

            ids = orjson.loads(payload)
            if not isinstance(ids, list):
                raise ValueError("not a list")
        except ValueError:
            log.warning("read memo: unreadable notification %.80r; clearing the memo", payload)
            self.memo.invalidate_all()
            return
        self.memo.invalidate(str(i) for i in ids)

    async def _run(self) -> None:
        wait_s = RECONNECT_S[0]
        while True:
            try:
                await self._listen_once()
                log.warning("read memo: listener connection lost; reads go to the database")
                wait_s = RECONNECT_S[0]
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # unreachable server, failed heartbeat, lost connection
                log.warning("read memo: not listening (%s: %s)", type(exc).__name__, exc)
            finally:
                self.memo.stop_listening()
                self.first_attempt.set()
            await asyncio.sleep(wait_s)
            wait_s = min(2 * wait_s, RECONNECT_S[1])

    async def _listen_once(self) -> None:
        """One listening connection, until it is lost or fails its heartbeat (raises)."""
        import asyncpg

        conn = await asyncpg.connect(
            self.dsn,
            timeout=CONNECT_TIMEOUT_S,
            server_settings={"application_name": LISTENER_APPLICATION_NAME},
        )
        lost = asyncio.Event()
        try:
            conn.add_termination_listener(lambda _c: lost.set())
            await conn.add_listener(CHANNEL, self._notified)
            # only now: a change committed before LISTEN took effect was never notified
            self.memo.start_listening()
            self.first_attempt.set()
            log.info("read memo: listening on %s", CHANNEL)
            while not lost.is_set():
                try:
                    await asyncio.wait_for(lost.wait(), HEARTBEAT_S)
                except TimeoutError:
                    await asyncio.wait_for(conn.fetchval("SELECT 1"), HEARTBEAT_S)
        finally:
            self.memo.stop_listening()
            if not conn.is_closed():
                conn.terminate()


class PublishedReads:
    """One segment's Feature and a bbox page of Features, for coroutine handlers.

    `open()` makes the asyncpg pool (PostgreSQL only, `max_size` connections, none opened
    before the first read) and, with `memo_bytes` > 0, the memo and its listener; without
    it, or on SQLite, the reads run in a worker thread.
    """

    def __init__(self, db: Database) -> None:
        self.db = db
        self._pool: Any = None
        self.memo: ReadMemo | None = None
        self._listener: _Listener | None = None
        self._refreshes: set[asyncio.Task[Any]] = set()

    @property
    def on_event_loop(self) -> bool:
        """True when the reads run over asyncpg (no worker thread)."""
        return self._pool is not None

    async def open(
        self,
        *,
        max_size: int,
        statement_cache_size: int = 100,
        memo_bytes: int = 0,
        memo_ttl_s: float = 60.0,
        memo_stale_s: float = 0.0,
    ) -> None:
        """`memo_bytes`: the memo's size (0: no memo); `memo_ttl_s`: an answer's life;
        `memo_stale_s`: how long past it an answer is served while it is refreshed
        (`ReadMemo`). Waits for the listener's first attempt (at most the connect timeout)."""
        if not self.db.is_postgresql or self._pool is not None:
            return
        import asyncpg

        dsn = asyncpg_dsn(self.db.url)
        self._pool = await asyncpg.create_pool(
            dsn,
            min_size=0,
            max_size=max_size,
            statement_cache_size=statement_cache_size,
            reset=_keep_session,
            timeout=CONNECT_TIMEOUT_S,
        )
        if memo_bytes > 0:
            self.memo = ReadMemo(memo_bytes, memo_ttl_s, stale_s=memo_stale_s)
            self._listener = _Listener(dsn, self.memo)
            self._listener.start()
            # on a timeout it keeps trying; the reads go to the database meanwhile
            with suppress(TimeoutError):
                await asyncio.wait_for(self._listener.first_attempt.wait(), CONNECT_TIMEOUT_S)

    async def _served(
        self,
        kept: T | None,
        refresh: bool,
        remember: Callable[[], Coroutine[Any, Any, T]],
        forget: Callable[[], None],
    ) -> T:
        """The memo's answer (`lookup_*`): the kept one, refreshed in the background when it
        asks for it (`forget` drops it should that refresh fail), or, when none is kept, read
        from the database and remembered."""
        if kept is None:
            return await remember()
        if refresh:
            self._in_background(remember(), forget)
        return kept

    def _in_background(self, refresh: Coroutine[Any, Any, Any], forget: Callable[[], None]) -> None:
        """Run a memo refresh without making the reader wait; it is dropped at `close`."""
        task = asyncio.get_running_loop().create_task(refresh)
        self._refreshes.add(task)
        task.add_done_callback(lambda done: self._refreshed(done, forget))

    def _refreshed(self, task: asyncio.Task[Any], forget: Callable[[], None]) -> None:
        self._refreshes.discard(task)
        if not task.cancelled() and task.exception() is not None:
            # the kept answer is not served stale; the next read goes to the database
            forget()
            log.info("read memo: a background refresh failed: %r", task.exception())

    async def close(self) -> None:
        refreshes, self._refreshes = list(self._refreshes), set()
        for task in refreshes:
            task.cancel()
        await asyncio.gather(*refreshes, return_exceptions=True)
        listener, self._listener = self._listener, None
        if listener is not None:
            await listener.stop()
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
        memo = self.memo
        if memo is None:
            return await self._read_feature(segment_id, min_devices, with_profile)
        key = (segment_id, min_devices, with_profile)
        return await self._served(
            *memo.lookup_segment(key),
            lambda: self._remember_feature(memo, key),
            lambda: memo.forget_segment(key),
        )

    async def _remember_feature(
        self, memo: ReadMemo, key: tuple[str, int, bool]
    ) -> features.FeatureBytes | None:
        ticket = memo.ticket()
        found = await self._read_feature(*key)
        if found is not None:
            memo.put_segment(key, found, ticket)
        else:  # no longer published (its change's notification drops it too)
            memo.forget_segment(key)
        return found

    async def _read_feature(
        self, segment_id: str, min_devices: int, with_profile: bool
    ) -> features.FeatureBytes | None:
        row = await self._fetch_one(
            _compiled("one", with_profile), {"segment_id": segment_id, "min_devices": min_devices}
        )
        if row is None:
            return None
        if row[1] is not None:
            return features.FeatureBytes(row[0], row[1], row[2])
        completed = await self._complete([row], with_profile)
        return completed[0] if completed else None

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
        memo = self.memo
        if memo is None:
            return await self._page(bbox, min_devices, after, limit, with_profile)
        key = (bbox, min_devices, after, limit, with_profile)
        return await self._served(
            *memo.lookup_page(key),
            lambda: self._remember_page(memo, key),
            lambda: memo.forget_page(key),
        )

    async def _remember_page(
        self, memo: ReadMemo, key: tuple[BBox, int, str | None, int, bool]
    ) -> features.JoinedPage:
        ticket = memo.ticket()
        found = await self._page(*key)
        memo.put_page(key, found, ticket)
        return found

    async def _page(
        self, bbox: BBox, min_devices: int, after: str | None, limit: int, with_profile: bool
    ) -> features.JoinedPage:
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
