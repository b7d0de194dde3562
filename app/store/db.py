"""Engines, sessions and the unit of work; SQLite tuned to be a safe embedded default."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, Update, create_engine, event, make_url
from sqlalchemy.orm import Session, sessionmaker

SQLITE_BUSY_TIMEOUT_MS = 30_000
# AnyIO's default thread limiter runs 40 synchronous handlers at once
DEFAULT_POOL_SIZE = 40
DEFAULT_MAX_OVERFLOW = 8
_BEGIN_OPTION = "roadgrade_sqlite_begin"


def _configure_sqlite(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        # The driver's own implicit BEGIN is switched off so that SQLAlchemy's "begin" event
        # below decides: BEGIN IMMEDIATE for writers takes the write lock up front, which avoids
        # SQLITE_BUSY on a read-to-write upgrade (busy_timeout does not help there).
        dbapi_conn.isolation_level = None
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=FULL")  # an acknowledged upload survives a power cut
        cur.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Any) -> None:
        mode = conn.get_execution_options().get(_BEGIN_OPTION, "DEFERRED")
        conn.exec_driver_sql(f"BEGIN {mode}")


def make_engine(url: str, **kwargs: Any) -> Engine:
    """An engine for `url`; creates the SQLite file's folder when needed."""
    u = make_url(url)
    if u.get_backend_name() == "sqlite":
        if u.database and u.database != ":memory:":
            Path(u.database).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(
            url, connect_args={"check_same_thread": False, "timeout": 30}, **kwargs
        )
        _configure_sqlite(engine)
        return engine
    # Sized by the caller to its concurrency (the API: its thread pool), so that a busy
    # process reuses connections instead of opening overflow ones per request. No ping per
    # checkout: a connection the server dropped fails one statement, which invalidates the
    # pool (SQLAlchemy's disconnect handling) and is answered 503 "retry".
    kwargs.setdefault("pool_size", DEFAULT_POOL_SIZE)
    kwargs.setdefault("max_overflow", DEFAULT_MAX_OVERFLOW)
    kwargs.setdefault("pool_pre_ping", False)
    return create_engine(url, **kwargs)


class Database:
    """One engine and its session factories.

    `session(write=True)` on SQLite starts its transactions with BEGIN IMMEDIATE (one writer at a
    time, waiting up to the busy timeout); reads use deferred transactions and run concurrently
    with the writer thanks to WAL.
    """

    def __init__(self, url: str, **engine_kwargs: Any) -> None:
        self.url = url
        self.engine = make_engine(url, **engine_kwargs)
        self.dialect = self.engine.dialect.name
        self._read = sessionmaker(self.engine, expire_on_commit=False)
        if self.dialect == "sqlite":
            writer = self.engine.execution_options(**{_BEGIN_OPTION: "IMMEDIATE"})
            self._write = sessionmaker(writer, expire_on_commit=False)
            self._snapshotless = self._read
        else:
            self._write = self._read
            # no BEGIN/COMMIT round trips for reads that need no snapshot
            autocommit = self.engine.execution_options(isolation_level="AUTOCOMMIT")
            self._snapshotless = sessionmaker(autocommit, expire_on_commit=False)

    @property
    def is_postgresql(self) -> bool:
        return self.dialect == "postgresql"

    def session(self, *, write: bool = True) -> Session:
        return (self._write if write else self._read)()

    @contextmanager
    def unit_of_work(self, *, write: bool = True) -> Iterator[Session]:
        """Commit on success, roll back on error, always close."""
        session = self.session(write=write)
        try:
            yield session
            session.commit()
        except BaseException:
            session.rollback()
            raise
        finally:
            session.close()

    @contextmanager
    def reading(self) -> Iterator[Session]:
        """A session for statements that need no common snapshot (each one sees committed
        data): autocommit on PostgreSQL, a deferred transaction on SQLite. Always closed,
        never commits."""
        session = self._snapshotless()
        try:
            yield session
        finally:
            session.close()

    def dispose(self) -> None:
        self.engine.dispose()


def updated_one(session: Session, stmt: Update) -> bool:
    """Run a conditional UPDATE without synchronising the session's objects; True when it
    changed exactly one row (the caller won the race the condition settles)."""
    result = session.execute(stmt.execution_options(synchronize_session=False))
    return bool(result.rowcount == 1)  # type: ignore[attr-defined]


def ping(session: Session) -> bool:
    """True when the database answers a trivial query (health checks)."""
    from sqlalchemy import text
    from sqlalchemy.exc import SQLAlchemyError

    try:
        session.execute(text("SELECT 1"))
    except SQLAlchemyError:
        return False
    return True
