"""Where a new live session is labelled: here, or on one of this instance's labelling
processes (`service.live.processes`; docs/live.md, "Labelling processes").

The process that labels the fewest active sessions takes the start, this one first
among equals; one that refuses it (503: full, or not answering) passes it on to the
next. A session fed from ROS 2 keys stays here, where the lab's bridge connects, and a
start forwarded here by another instance is answered here.
"""

from __future__ import annotations

import json
import logging

import httpx
from fastapi import Request, Response
from sqlalchemy.orm import Session

from service.api.deps import Reads
from service.api.forwarding import FORWARDED_BY
from service.live import ownership
from service.live.bridge import Admission
from service.store import queries
from service.store.models import ServiceInstance

log = logging.getLogger("mdssb.instances")


def start_elsewhere(request: Request, read: Reads, body) -> Response | None:
    """The answer of the labelling process that takes the start ``request`` (its
    validated ``body``, a `SessionIn`), or None when this process takes it (or every
    process is full: this one's admission then says why). Holds no transaction while
    another process answers."""
    labellers = request.app.state.labellers
    if labellers is None or body.ros is not None or request.headers.get(FORWARDED_BY):
        return None
    bridge = request.app.state.live
    others, counts = read(lambda db: _candidates(db, bridge.name, labellers.names))
    order = sorted([bridge.name, *others],
                   key=lambda name: (counts.get(name, 0), name != bridge.name))
    content = body.model_dump_json(exclude_unset=True).encode()
    for name in order:
        if name == bridge.name:
            try:
                bridge.admit()
            except Admission:
                continue
            return None
        try:
            answer = request.app.state.forwarder.start(request, others[name], content)
        except httpx.HTTPError as e:  # just died: the next one
            log.warning("labelling process %s did not take a start: %s", name, e)
            continue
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
    for row in others.values():
        db.expunge(row)  # read after the unit of work
    return others, queries.active_sessions_per_instance(db, [me, *others])
