"""Where a new live session is labelled: here, or on one of this instance's labelling
processes (`service.live.processes`; docs/live.md, "Labelling processes").

The process that labels the fewest active sessions takes the start (those placed in
the last second counted too), this one first among equals; one that refuses it (503:
full) or cannot be connected to passes it on to the next. A session fed from ROS 2
keys stays here, where the lab's bridge connects, and a start forwarded here by
another instance is answered here.
"""

from __future__ import annotations

import json
import logging

import httpx
from fastapi import Request, Response
from sqlalchemy.orm import Session

from service.api.deps import Reads
from service.api.errors import Problem
from service.api.forwarding import FORWARDED_BY
from service.live import ownership
from service.live.bridge import Admission
from service.store import queries
from service.store.models import ServiceInstance

log = logging.getLogger("mdssb.instances")


def start_elsewhere(request: Request, read: Reads, body, key: str | None, route: str
                    ) -> Response | None:
    """The answer of the labelling process that takes the start ``request`` (its
    validated ``body``, a `SessionIn`), or None when this process takes it (or every
    process is full: this one's admission then says why). Holds no transaction while
    another process answers.

    A start repeated with the `Idempotency-Key` ``key`` of one already answered is
    answered here, from the stored answer, wherever its session is labelled.

    Raises
    ------
    Problem
        503 when the process the start went to took it in but did not answer in time:
        it may still store the session, so no other process is asked.
    """
    labellers = request.app.state.labellers
    if labellers is None or body.ros is not None or request.headers.get(FORWARDED_BY):
        return None
    if key and read(lambda db: queries.find_idempotent(db, key, route)) is not None:
        return None
    bridge = request.app.state.live
    others, counts = read(lambda db: _candidates(db, bridge.name, labellers.names))
    order = labellers.rank(counts, [bridge.name, *others])
    content = body.model_dump_json(exclude_unset=True).encode()
    for tried, name in enumerate(order):
        if tried:
            labellers.placed(name)
        if name == bridge.name:
            try:
                bridge.admit()
            except Admission:
                continue
            return None
        try:
            answer = request.app.state.forwarder.start(request, others[name], content)
        except (httpx.ConnectError, httpx.ConnectTimeout, httpx.PoolTimeout) as e:
            log.warning("labelling process %s did not take a start: %s", name, e)
            continue  # it never saw the start: dead, or not listening yet
        except httpx.HTTPError as e:
            raise Problem(503, "Service unavailable",
                          f"labelling process {name} took the start but did not answer "
                          f"({type(e).__name__}); send it again, with the same "
                          "Idempotency-Key if it had one",
                          headers={"Retry-After": "1"}) from None
        if answer.status_code == 201:
            bridge.owned.expect_elsewhere(json.loads(answer.body)["id"])
        if answer.status_code != 503:
            return answer
    return None


def _candidates(db: Session, me: str, processes: list[str]
                ) -> tuple[dict[str, ServiceInstance], dict[str, int]]:
    """The live ones of ``processes`` by name, and the active sessions of each and of
    ``me``."""
    others = {row.name: row for row in ownership.live_instances(db, processes)}
    return others, queries.active_sessions_per_instance(db, [me, *others])
