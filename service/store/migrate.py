"""Bring the database to the newest schema; safe when several processes start at once."""

from __future__ import annotations

import fcntl
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from alembic import command
from alembic.config import Config
from sqlalchemy import text
from sqlalchemy.engine import make_url

from service.store.engine import make_engine

MIGRATIONS = Path(__file__).resolve().parents[2] / "migrations"
# Any fixed number: every MDSSB process takes the same PostgreSQL advisory lock.
_LOCK_KEY = 0x4D445353  # "MDSS"


def alembic_config(url: str) -> Config:
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return config


def upgrade(url: str) -> None:
    """Run every pending migration in one transaction.

    SQLite: a file lock beside the database (see `_sqlite_file_lock`), and the
    transaction starts with BEGIN IMMEDIATE (see `service.store.engine`), so a second process waits
    for the first and then finds nothing to do. PostgreSQL: a transaction advisory lock
    does the same.
    """
    with _sqlite_file_lock(url):
        engine = make_engine(url)
        try:
            config = alembic_config(url)
            with engine.begin() as connection:
                if connection.dialect.name == "postgresql":
                    connection.execute(text("SELECT pg_advisory_xact_lock(:key)"),
                                       {"key": _LOCK_KEY})
                config.attributes["connection"] = connection
                command.upgrade(config, "head")
        finally:
            engine.dispose()


@contextmanager
def _sqlite_file_lock(url: str) -> Iterator[None]:
    """Hold ``<database>.migrate.lock`` while migrating a SQLite file.

    BEGIN IMMEDIATE serialises the migrations themselves, but not the first connection's
    switch of a new file to WAL, which two processes starting at once can race into
    "database is locked". An exclusive lock on a file beside the database serialises
    everything, the first connection included.
    """
    database = make_url(url).database if url.startswith("sqlite") else None
    if not database or database == ":memory:":
        yield
        return
    path = Path(database)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".migrate.lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def current(url: str) -> str | None:
    """The revision the database is at (None before the first migration)."""
    from alembic.runtime.migration import MigrationContext

    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            return MigrationContext.configure(connection).get_current_revision()
    finally:
        engine.dispose()
