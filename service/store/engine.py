"""Engine and sessions for SQLite (WAL, busy timeout, immediate writes) and PostgreSQL."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker

# Writers wait this long for the lock rather than failing with "database is locked".
SQLITE_BUSY_TIMEOUT_MS = 30_000
READ_ONLY = "mdssb_read_only"


def make_engine(url: str) -> Engine:
    """An engine for ``url``; SQLite gets WAL, a busy timeout and BEGIN IMMEDIATE."""
    if url.startswith("sqlite"):
        engine = create_engine(url, connect_args={"check_same_thread": False,
                                                  "timeout": SQLITE_BUSY_TIMEOUT_MS / 1000})

        @event.listens_for(engine, "connect")
        def _connect(dbapi_connection, _record):
            # Let SQLAlchemy issue BEGIN itself (below) instead of pysqlite's deferred one.
            dbapi_connection.isolation_level = None
            cursor = dbapi_connection.cursor()
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute("PRAGMA synchronous=NORMAL")
            cursor.close()

        @event.listens_for(engine, "begin")
        def _begin(connection):
            # Taking the write lock up front means a transaction never has to upgrade a
            # read lock later, the upgrade that fails under concurrency. A read-only
            # transaction (see `begin_read_only`) must not hold that lock: in WAL mode it reads
            # a snapshot and never blocks a writer.
            if connection.get_execution_options().get(READ_ONLY):
                connection.exec_driver_sql("BEGIN")
            else:
                connection.exec_driver_sql("BEGIN IMMEDIATE")

        return engine
    return create_engine(url, pool_pre_ping=True)


def begin_read_only(session: Session) -> Session:
    """Start ``session``'s transaction as a reader (no write lock on SQLite)."""
    session.connection(execution_options={READ_ONLY: True})
    return session


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


@contextmanager
def transaction(factory: sessionmaker[Session], read_only: bool = False) -> Iterator[Session]:
    """One unit of work: committed when the block succeeds, rolled back when it raises.

    ``read_only`` starts it as a reader (see `begin_read_only`).
    """
    session = factory()
    if read_only:
        begin_read_only(session)
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()
