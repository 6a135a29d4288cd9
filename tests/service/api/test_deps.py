"""The request's unit of work: what a route leaves for after the commit runs only then."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from sqlalchemy import func, select

from service.api.deps import after_commit, get_db
from service.store import migrate
from service.store.engine import make_engine, make_sessionmaker, transaction
from service.store.models import IdempotentRequest


@pytest.fixture
def sessions(tmp_path):
    url = f"sqlite:///{tmp_path / 'mdssb.db'}"
    migrate.upgrade(url)
    engine = make_engine(url)
    yield make_sessionmaker(engine)
    engine.dispose()


def _request(sessions, method="POST"):
    return SimpleNamespace(method=method, app=SimpleNamespace(state=SimpleNamespace(
        sessions=sessions)))


def _stored(sessions) -> int:
    with transaction(sessions, read_only=True) as db:
        return db.scalar(select(func.count()).select_from(IdempotentRequest))


def _row(key: str) -> IdempotentRequest:
    return IdempotentRequest(key=key, route="r", fingerprint="f", status_code=201, body="{}")


def test_an_action_runs_after_the_commit_not_when_a_savepoint_is_released(sessions):
    seen = []
    dependency = get_db(_request(sessions))
    db = next(dependency)
    db.add(_row("a"))
    after_commit(db, lambda: seen.append(_stored(sessions)))
    with db.begin_nested():  # what idempotency does to store its answer
        db.add(_row("b"))
    assert seen == []
    with pytest.raises(StopIteration):
        next(dependency)  # the route returned: the dependency commits
    # The action ran once, and saw both rows stored by then.
    assert seen == [2]


def test_an_action_does_not_run_when_the_route_raises(sessions):
    seen = []
    dependency = get_db(_request(sessions))
    db = next(dependency)
    db.add(_row("a"))
    after_commit(db, lambda: seen.append("ran"))
    with pytest.raises(RuntimeError):
        dependency.throw(RuntimeError("the route failed"))
    assert seen == [] and _stored(sessions) == 0
