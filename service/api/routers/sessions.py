"""Live student sessions (docs/live.md): start, state, events (SSE), end, promote, list.

Any instance answers for any session: one that another live instance labels is
forwarded there (`service.api.forwarding`).
"""

from __future__ import annotations

import asyncio
import json
import re
import secrets
from collections.abc import AsyncIterator, Callable
from datetime import datetime
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Header, Query, Request
from fastapi.responses import JSONResponse
from fastapi.sse import EventSourceResponse, ServerSentEvent
from pydantic import BaseModel, ConfigDict, Field, field_validator
from starlette.concurrency import run_in_threadpool

from mdssb import InputError, teeth
from service.api import idempotency, limits, placement
from service.api.deps import (
    SESSION,
    STUDENT,
    TEACHERS,
    AnyCaller,
    Caller,
    DbSession,
    EndingCaller,
    Pagination,
    Reads,
    ShortReads,
    after_commit,
    bridge_of,
    token_hash,
)
from service.api.errors import ERROR_RESPONSES, Problem, field_problem, found
from service.api.forwarding import FORWARDED_BY
from service.api.schemas import ExtractionOut, SessionStateName, ToothFrameIn
from service.ingest import UploadError, metadata_fields, upload_from_arrays
from service.ingest.ros_messages import POSE_TYPES
from service.jobs.params import Integer
from service.live import ownership
from service.live.bridge import LiveBridge
from service.live.ownership import OwnedElsewhere
from service.live.sealing import FORMAT as SEALED_FORMAT
from service.live.wire import ROW_WIDTH, SESSIONS_ROOT, keys
from service.store import queries
from service.store.states import SessionState

router = APIRouter(prefix="/v1/sessions", tags=["sessions"], responses=ERROR_RESPONSES)

_POLL_S = 0.05
_ROUTE = "POST /v1/sessions"
#: Every valid FDI code, so the OpenAPI document says exactly which teeth exist.
_FDI_CODES = sorted(t.fdi for t in teeth.all_teeth())


#: One Zenoh key without wildcards, for the OpenAPI document (`RosIn._one_key` checks it
#: with messages that say what is wrong).
_KEY = r"^(?!@)[^/*$?#\x00-\x20\x7f]+(/(?!@)[^/*$?#\x00-\x20\x7f]+)*$"


class RosIn(BaseModel):
    """The ROS 2 topics of a session's rig, as Zenoh's ROS 2 bridge puts them on keys
    (docs/ros2.md): the topic ``/lbr/state/pose`` is the key ``lbr/state/pose``."""

    model_config = ConfigDict(extra="forbid", strict=True)

    pose_key: str = Field(min_length=1, max_length=200, json_schema_extra={"pattern": _KEY},
                          description="the key of the forceps' pose topic")
    wrench_key: str = Field(min_length=1, max_length=200,
                            json_schema_extra={"pattern": _KEY},
                            description="the key of the jaw's wrench topic "
                                        "(geometry_msgs/msg/WrenchStamped)")
    pose_type: Literal[POSE_TYPES] = Field(
        default=POSE_TYPES[0], description="the pose topic's message type")
    frame_id: str | None = Field(
        default=None, min_length=1, max_length=200,
        description="the frame every message must be in (default: the first message's)")

    @field_validator("pose_key", "wrench_key")
    @classmethod
    def _one_key(cls, key: str) -> str:
        """One Zenoh key, as the bridge makes it of a topic: no wildcard, no empty chunk."""
        if key.startswith("/"):
            raise ValueError(f"a key has no leading '/': the bridge puts the topic {key} on "
                             f"the key {key.strip('/')}")
        if "" in key.split("/"):
            raise ValueError("a key has no empty chunk ('//' or a trailing '/')")
        if any(chunk.startswith("@") for chunk in key.split("/")):
            raise ValueError("a chunk starting with @ is Zenoh's own (@/ is its admin "
                             "space), never a topic's")
        if not re.fullmatch(_KEY, key):  # fullmatch: a "$" of Python's takes a last "\n"
            raise ValueError("one key, without the wildcards * and $* or the characters "
                             "? #, spaces and control characters")
        return key


class SessionIn(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    library_id: str = Field(min_length=1, max_length=64)
    tooth: Integer = Field(ge=11, le=85, description="FDI code",
                           json_schema_extra={"enum": _FDI_CODES})
    student: str | None = Field(
        default=None, min_length=1, max_length=200,
        description="whose session it is: for a student token, its own name (the default; "
                    "another is refused with 403); a teacher names any student (required)")
    tooth_frame: ToothFrameIn | None = None
    lookahead_s: float = Field(default=1.0, ge=0.1, le=10.0,
                               description="signal needed past a window before it is "
                                           "labelled (the zero-phase filter's look-ahead)")
    ros: RosIn | None = Field(
        default=None, description="a rig on ROS 2: the session takes its samples from these "
                                  "keys instead of its samples_key (docs/ros2.md)")


class Counts(BaseModel):
    received: int = 0
    stored: int = 0
    duplicates: int = 0
    reordered: int = 0
    late: int = 0
    gaps: int = 0
    missing: int = 0
    rejected: int = 0
    segments: int = 0
    primitives: int = 0


class SessionSummary(BaseModel):
    id: str
    library_id: str
    tooth: int
    group: str
    student: str
    state: SessionStateName
    lookahead_s: float
    last_seq: int | None
    samples_key: str
    labels_key: str
    feedback_key: str
    extraction_id: str | None
    ros: RosIn | None = Field(description="the ROS 2 keys it takes its samples from; null "
                                          "when its rig sends them to samples_key")
    created_at: datetime
    ended_at: datetime | None


#: How the session's payloads travel (docs/live.md, "Sealed payloads").
Sealing = Annotated[Literal["mdssb.sealed.v1"] | None, Field(
    description="mdssb.sealed.v1: every payload on the session's keys is sealed with its "
                "token; null: plain (a service without tokens, on loopback)")]


class SessionCreated(SessionSummary):
    token: str = Field(description="good for this session only; shown once")
    endpoints: list[str] = Field(description="where the service's Zenoh session listens")
    sealing: Sealing


class SessionOut(SessionSummary):
    resume_from: int | None = Field(
        default=None, description="an active session's first seq a rig that resumes "
                                  "sends from (every row before it was taken): last_seq + 1 "
                                  "unless rows wait for a hole before them, as after a "
                                  "restart; null once ended")
    endpoints: list[str] = Field(
        description="where the rig of an active session connects: the Zenoh endpoints of "
                    "the instance that labels it (after a takeover, the new one's); empty "
                    "once it has ended")
    sealing: Sealing
    counts: Counts
    labels: dict = Field(description="segment_labels (one cluster per window, -1: none) "
                                     "and primitives (instances with start/end samples)")
    feedback: dict | None


Verdict = Literal["less", "as much", "more"] | None


class SessionGlance(BaseModel):
    """An active session at a glance, for a class overview without a stream per session."""

    seconds: float = Field(description="seconds of motion labelled so far")
    segments: int = Field(description="windows labelled so far")
    movement: str | None = Field(description="kind of the latest primitive instance")
    recommended: str | None = Field(description="the movement recommended for the tooth "
                                                "(null before the first feedback)")
    evidence: bool = Field(description="enough motion to compare with the experts")
    assessment: dict[str, Verdict] | None = Field(
        description="the latest feedback's verdict per movement kind")
    summary: str | None = Field(description="the latest feedback's summary")


class SessionItem(SessionSummary):
    glance: SessionGlance | None = Field(
        description="an active session labelled by the instance answering, now; null for "
                    "an ended one or one another instance labels (GET /v1/sessions/{id})")


class SessionPage(BaseModel):
    items: list[SessionItem]
    total: int


class PromoteIn(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    successful: bool
    specimen: str = Field(default="", max_length=200)
    notes: str = Field(default="", max_length=10_000)


def _summary(row) -> dict:
    return {
        "id": row.id, "library_id": row.library_id, "tooth": row.tooth, "group": row.group,
        "student": row.student, "state": row.state, "lookahead_s": row.lookahead_s,
        "last_seq": row.last_seq, "extraction_id": row.extraction_id, "ros": row.ros or None,
        "created_at": row.created_at, "ended_at": row.ended_at, **keys(row.id),
    }


def _state(bridge: LiveBridge, row) -> dict:
    """The session as GET returns it: live state when active, the stored summary else.

    Raises `OwnedElsewhere` when another live instance labels it.
    """
    live = bridge.get(row.id) if row.state == SessionState.ACTIVE else None
    if live is not None:
        with live.lock:
            snapshot = live.snapshot()
        return {**_summary(row), **snapshot, "state": row.state,
                "endpoints": bridge.endpoints, "sealing": _sealing(bridge)}
    summary = row.summary or {}
    return {**_summary(row), "counts": row.counts or {},
            "labels": summary.get("labels") or {"segment_labels": [], "primitives": []},
            "feedback": summary.get("feedback"), "endpoints": [],
            "sealing": _sealing(bridge)}


def _sealing(bridge: LiveBridge) -> str | None:
    return SEALED_FORMAT if bridge.sealed else None


def _here_or_forwarded(request: Request, answer: Callable[[], dict]):
    """``answer()`` when this instance labels the session, else the owner's answer."""
    try:
        return answer()
    except OwnedElsewhere as moved:
        return request.app.state.forwarder.send(request, moved)


@router.post("", status_code=201, response_model=SessionCreated,
             responses={**limits.TOO_MANY, **limits.FULL})
def start_session(body: SessionIn, request: Request, session: DbSession, read: ShortReads,
                  caller: AnyCaller,
                  idempotency_key: Annotated[str | None, Header(max_length=200)] = None):
    if caller.role == SESSION:
        raise Problem(403, "Forbidden", "a session token cannot start another session")
    bridge = bridge_of(request)
    # Before the unit of work begins: on SQLite it holds the write lock, which the
    # process that takes the start needs.
    elsewhere = placement.start_elsewhere(request, read, body, idempotency_key, _ROUTE)
    if elsewhere is not None:
        return elsewhere
    # The caller is part of the request: another caller reusing a key must not be handed
    # this caller's session.
    print_ = idempotency.fingerprint(json.dumps(body.model_dump(), sort_keys=True).encode(),
                                     (caller.token_hash or caller.role).encode())
    answer = idempotency.replay(session, idempotency_key, _ROUTE, print_)
    if answer is not None:
        return _replayed(session, bridge, answer)
    try:
        tooth = teeth.tooth(body.tooth)
    except InputError as e:
        raise field_problem(e.field, e.detail) from None
    found(queries.get_library(session, body.library_id), "library", body.library_id)
    student = _student(body, caller)
    ros = _ros_keys(session, body.ros)
    limits.check_session_start(session, request.app.state.settings, bridge, caller)
    limits.check_capacity(bridge)
    token = secrets.token_urlsafe(32)
    row = queries.add_live_session(
        session, library_id=body.library_id, tooth=tooth.fdi, group=tooth.group,
        student=student, lookahead_s=body.lookahead_s,
        tooth_frame=body.tooth_frame.model_dump() if body.tooth_frame else None,
        token_hash=token_hash(token),
        owner_hash=caller.token_hash, counts={},
        instance=bridge.name, ros=ros)
    if ros is not None and not queries.claim_ros_keys(session, row.id, [ros["pose_key"],
                                                                       ros["wrench_key"]]):
        # Another start named one of them at the same time, and came first.
        raise field_problem("ros.pose_key", f"{ros['pose_key']} or {ros['wrench_key']} "
                                            "feeds another active session; end it first",
                            status=409)
    try:
        live = bridge.prepare(session, row)
    except InputError as e:  # the labeller refused the tooth frame
        raise field_problem("tooth_frame", str(e)) from None
    # Stored without its token: the service keeps only the token's hash.
    out = SessionCreated.model_validate(
        {**_summary(row), "token": "", "endpoints": bridge.endpoints,
         "sealing": _sealing(bridge)}).model_dump(mode="json")
    answer = idempotency.respond(session, idempotency_key, _ROUTE, print_, 201, out)
    if answer.headers.get("Idempotent-Replayed"):
        # A concurrent request with the same key stored its session first; this row was
        # rolled back with the transaction.
        return _replayed(session, bridge, answer)
    # The bridge learns of the session once its row is committed (before the answer
    # is sent), so stored samples never precede their row.
    after_commit(session, lambda: bridge.register(row.id, live))
    return {**out, "token": token}


def _ros_keys(session, ros: RosIn | None) -> dict | None:
    """The session's ROS settings, once its keys are checked: two keys, neither among
    the service's own nor taken by another active session (409)."""
    if ros is None:
        return None
    for name in ("pose_key", "wrench_key"):
        if getattr(ros, name).split("/")[0] == SESSIONS_ROOT:
            raise field_problem(f"ros.{name}", f"{SESSIONS_ROOT}/... holds the service's own "
                                               "keys; name the key of the rig's ROS topic")
    if ros.pose_key == ros.wrench_key:
        raise field_problem("ros.wrench_key", "the same key as ros.pose_key: pose and "
                                              "wrench come on two topics")
    taken = {key: session_id for session_id, other in queries.active_ros_sessions(
        session).items() for key in (other["pose_key"], other["wrench_key"])}
    for name in ("pose_key", "wrench_key"):
        key = getattr(ros, name)
        if key in taken:
            raise field_problem(f"ros.{name}", f"{key} feeds active session {taken[key]}; "
                                               "end it first", status=409)
    return ros.model_dump()


def _student(body: SessionIn, caller: Caller) -> str:
    """Whose session it is: a student's own (its token's name), a teacher's choice."""
    if caller.role == STUDENT:
        if body.student is not None and body.student != caller.name:
            detail = f"a student token starts sessions of its own student, {caller.name!r}"
            raise Problem(403, "Forbidden", f"student: {detail}",
                          [{"field": "student", "detail": detail}])
        return caller.name
    if body.student is None:
        raise field_problem("student", "required: the student whose session it is")
    return body.student


def _replayed(session, bridge: LiveBridge, answer: JSONResponse) -> JSONResponse:
    """The first answer to a repeated request, with a new token for its session.

    The first token was never stored, so it cannot be shown again; a retry is sent
    because its answer was lost, so the token it replaces was never seen either.
    """
    out = json.loads(answer.body)
    row = found(queries.get_live_session(session, out["id"]), "session", out["id"])
    token = secrets.token_urlsafe(32)
    row.token_hash = token_hash(token)
    # Where the session is labelled now: the first answer's endpoints may be those of an
    # instance that is gone, or of this one before a restart on port 0.
    owner = bridge.owned.owner(session, row.instance)
    if owner is None and row.state == SessionState.ACTIVE:
        bridge.expect(row.id)
    # The rig will seal with the new token; the running core must open with it.
    session_id, hashed = row.id, row.token_hash
    after_commit(session, lambda: bridge.reseal(session_id, hashed))
    return JSONResponse({**out, "token": token,
                         "endpoints": owner.endpoints if owner else bridge.endpoints},
                        status_code=answer.status_code, headers={"Idempotent-Replayed": "true"})


@router.get("", response_model=SessionPage)
def list_sessions(request: Request, read: ShortReads, caller: AnyCaller, paging: Pagination,
                  state: SessionStateName | None = None,
                  student: Annotated[str | None, Query(max_length=200)] = None,
                  library_id: Annotated[str | None, Query(max_length=64)] = None,
                  tooth: Annotated[int | None, Query(ge=11, le=85)] = None):
    filters = {"state": state, "student": student, "library_id": library_id, "tooth": tooth}
    if caller.role == STUDENT:
        filters["owner_hash"] = caller.token_hash
    elif caller.role == SESSION:
        raise Problem(403, "Forbidden", "a session token reads its own session only")
    # Read before asking other instances: no unit of work is held while they answer.
    rows, total = read(lambda db: queries.list_live_sessions(db, filters, paging.limit,
                                                             paging.offset))
    # The sessions labelled here from memory, those of other live instances asked of
    # them: a listing takes no session over, and answers while the live bridge is down.
    bridge = request.app.state.live
    here = bridge.owned.snapshot() if bridge is not None and bridge.is_open else {}
    glances = {r.id: _glance(here[r.id]) for r in rows
               if r.state == SessionState.ACTIVE and r.id in here}
    elsewhere = {r.instance for r in rows if r.state == SessionState.ACTIVE
                 and r.id not in here and r.instance is not None}
    if elsewhere and bridge is not None and not request.headers.get(FORWARDED_BY):
        elsewhere.discard(bridge.name)
        owners = read(lambda db: ownership.live_instances(db, sorted(elsewhere)))
        glances.update(request.app.state.forwarder.glances(request, owners))
    return {"items": [{**_summary(r), "glance": glances.get(r.id)} for r in rows],
            "total": total}


def _glance(live) -> dict:
    with live.lock:
        return live.glance()


def _readable_row(read: Reads, session_id: str, caller: Caller):
    """The session's row, if it exists and ``caller`` may read it (404, 403)."""
    row = read(lambda db: queries.get_live_session(db, session_id))
    found(row, "session", session_id)
    caller.require_reader_of(row)
    return row


# Neither route holds a transaction while it waits: a forwarded request waits for the
# owner, and an end for the bridge's own write (SQLite has one writer at a time).


@router.get("/{session_id}", response_model=SessionOut)
def get_session(session_id: str, request: Request, read: ShortReads, caller: AnyCaller):
    row = _readable_row(read, session_id, caller)
    bridge = bridge_of(request)
    return _here_or_forwarded(request, lambda: _state(bridge, row))


@router.post("/{session_id}/end", response_model=SessionOut)
def end_session(session_id: str, request: Request, read: ShortReads, caller: EndingCaller):
    row = _readable_row(read, session_id, caller)
    if row.state == SessionState.ENDED:
        raise Problem(409, "Conflict", "the session has already ended",
                      [{"field": "session_id", "detail": "state is ended"}])
    bridge = bridge_of(request)

    def end() -> dict:
        bridge.end(session_id)
        return _state(bridge, read(lambda db: queries.get_live_session(db, session_id)))

    return _here_or_forwarded(request, end)


@router.post("/{session_id}/promote", status_code=201, response_model=ExtractionOut)
def promote_session(session_id: str, body: PromoteIn, session: DbSession, caller: AnyCaller):
    """Keep an ended session as a student extraction of the library's recordings."""
    caller.require(*TEACHERS)
    row = found(queries.get_live_session(session, session_id), "session", session_id)
    if row.state != SessionState.ENDED:
        raise Problem(409, "Conflict", "end the session before promoting it",
                      [{"field": "session_id", "detail": f"state is {row.state}"}])
    if row.extraction_id is not None:
        raise Problem(409, "Conflict", f"already promoted to extraction {row.extraction_id}",
                      [{"field": "session_id", "detail": "already promoted"}])
    rows = queries.live_session_rows(session, session_id, ROW_WIDTH)
    if len(rows) == 0:
        raise field_problem("session_id", "the session stored no samples", status=409)
    rows = rows[rows[:, 0].argsort(kind="stable")]
    try:
        meta = metadata_fields({"tooth": row.tooth, "operator": row.student,
                                "operator_level": "student", "successful": body.successful,
                                "specimen": body.specimen, "notes": body.notes,
                                "tooth_frame": row.tooth_frame})
        upload = upload_from_arrays(meta, {
            "t": rows[:, 1], "position": rows[:, 2:5], "quaternion": rows[:, 5:9],
            "force": rows[:, 9:12], "torque": rows[:, 12:15]})
    except UploadError as e:
        raise Problem(422, "Invalid request", f"the stored samples: {e}",
                      e.to_dicts()) from None
    extraction = queries.add_extraction(session, upload.metadata(), upload.arrays())
    row.extraction_id = extraction.id
    return extraction


def _event_source(bridge: LiveBridge, read: Reads, session_id: str, caller: Caller):
    """The live session, or the stored log of an ended one (raises `OwnedElsewhere`)."""
    row = _readable_row(read, session_id, caller)
    if row.state == SessionState.ENDED:
        return None, row.events or []
    live = bridge.get(session_id)
    return live, None if live is not None else []


async def _events(session_id: str, request: Request, caller: AnyCaller, read: ShortReads,
                  last_event_id: Annotated[str | None, Header(max_length=20)] = None,
                  resume_from: Annotated[str | None, Query(
                      alias="last_event_id", max_length=20,
                      description="resume after this event id, as the Last-Event-ID header "
                                  "does (which wins when both are given): a new EventSource "
                                  "cannot send headers")] = None):
    """The events to stream, here or from the owner; checked before streaming starts, so
    that an error is an error answer. Held open until the stream ends, with one of the
    caller's stream slots (`limits.StreamSlots`)."""
    if last_event_id is None:
        last_event_id = resume_from
    bridge = bridge_of(request)
    with request.app.state.streams.hold(caller, request.app.state.settings):
        try:
            live, stored = await run_in_threadpool(_event_source, bridge, read, session_id,
                                                   caller)
        except OwnedElsewhere as moved:
            async with request.app.state.forwarder.events(request, moved) as events:
                yield events
            return
        start = int(last_event_id) + 1 if last_event_id and last_event_id.isdigit() else 0
        yield _local_events(request, live, stored, start)


@router.get("/{session_id}/events", response_class=EventSourceResponse,
            responses={200: {"description": "The session's events as Server-Sent Events: "
                             "`segment`, `primitive`, `gap`, `duplicate`, `rejected`, "
                             "`feedback` and a last `ended`; `id` counts events from 0."},
                       **limits.TOO_MANY})
async def session_events(events: Annotated[AsyncIterator[ServerSentEvent], Depends(_events)]
                         ) -> AsyncIterator[ServerSentEvent]:
    async for event in events:
        yield event


async def _local_events(request: Request, live, stored: list | None, start: int
                        ) -> AsyncIterator[ServerSentEvent]:
    """The events of a session labelled here, or the stored log of an ended one."""
    if live is None:  # ended: the stored log, then the stream closes
        for i, event in enumerate(stored[start:], start):
            yield ServerSentEvent(data=event, event=event["type"], id=str(i))
        return
    sent, feedback = start, None
    while True:
        with live.lock:
            new, latest, state = live.events.since(sent), live.feedback, live.state
        if latest is not None and latest is not feedback:
            feedback = latest
            yield ServerSentEvent(data=latest, event="feedback")
        for i, (kind, text) in enumerate(new, sent):
            yield ServerSentEvent(raw_data=text, event=kind, id=str(i))
        sent += len(new)
        if state != SessionState.ACTIVE and not new:
            return
        if await request.is_disconnected():
            return
        await asyncio.sleep(_POLL_S)
