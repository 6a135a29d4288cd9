"""SQLite: readers never hold the write lock, writers queue instead of failing."""

import threading
import time

from sqlalchemy import text

from service.store import migrate
from service.store.engine import begin_read_only, make_engine, make_sessionmaker, transaction
from service.store.models import Job


def test_a_long_read_does_not_block_a_write(tmp_path):
    url = f"sqlite:///{tmp_path / 'lock.db'}"
    migrate.upgrade(url)
    sessions = make_sessionmaker(make_engine(url))
    reader = begin_read_only(sessions())
    reader.execute(text("SELECT count(*) FROM jobs")).scalar()  # the read is open
    started = time.monotonic()
    with transaction(sessions) as writer:
        writer.add(Job(params={}, filter={}))
    assert time.monotonic() - started < 1.0  # not the 30 s busy timeout
    reader.close()


def test_concurrent_writers_wait_for_each_other(tmp_path):
    url = f"sqlite:///{tmp_path / 'writers.db'}"
    migrate.upgrade(url)
    sessions = make_sessionmaker(make_engine(url))
    errors = []

    def write(n):
        try:
            for _ in range(n):
                with transaction(sessions) as session:
                    session.add(Job(params={}, filter={}))
        except Exception as exc:  # noqa: BLE001 - any failure is the finding
            errors.append(exc)

    threads = [threading.Thread(target=write, args=(25,)) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    with transaction(sessions) as session:
        assert session.query(Job).count() == 100
