"""Every database query of the service, in one place."""

from __future__ import annotations

import numpy as np
from sqlalchemy import delete, func, insert, or_, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, defer

from mdssb import SAMPLE_ARRAYS
from service.store.codec import decode_array, encode_array
from service.store.models import (
    Extraction,
    ExtractionSamples,
    IdempotentRequest,
    Job,
    Library,
    LiveSession,
    LiveSessionChunk,
    LiveSessionRosKey,
    ServiceInstance,
    Sweep,
)
from service.store.states import JobKind, JobState, SessionState

#: The metadata columns of an extraction, filled from `Upload.metadata()`.
_EXTRACTION_FIELDS = ("tooth", "group", "jaw", "operator", "operator_level", "successful",
                      "specimen", "notes", "tooth_frame", "n_samples", "duration_s")
EXTRACTION_FILTERS = ("tooth", "group", "jaw", "operator", "operator_level", "successful")


def add_extraction(session: Session, metadata: dict, arrays: dict[str, np.ndarray]
                   ) -> Extraction:
    """Store a checked extraction: ``metadata`` and ``arrays`` as `Upload.metadata()` and
    `Upload.arrays()` (service.ingest) give them."""
    row = Extraction(**{name: metadata[name] for name in _EXTRACTION_FIELDS})
    row.samples = ExtractionSamples(**{name: encode_array(arrays[name])
                                       for name in SAMPLE_ARRAYS})
    session.add(row)
    session.flush()
    return row


def _seen_by(query, student: str | None):
    """``query`` of extractions narrowed to what the student whose token has the hash
    ``student`` sees: every extraction but a student's, and those promoted from its own
    live sessions. None: a teacher, who sees everything."""
    if student is None:
        return query
    own = select(LiveSession.extraction_id).where(LiveSession.owner_hash == student,
                                                  LiveSession.extraction_id.is_not(None))
    return query.where(or_(Extraction.operator_level != "student", Extraction.id.in_(own)))


def get_extraction(session: Session, extraction_id: str, student: str | None = None
                   ) -> Extraction | None:
    """The extraction, if it is stored and (``student``: see `_seen_by`) seen."""
    if student is None:
        return session.get(Extraction, extraction_id)
    return session.scalar(_seen_by(select(Extraction).where(Extraction.id == extraction_id),
                                   student))


def seen_extraction_ids(session: Session, ids: list[str], student: str | None,
                        batch: int = 500) -> set[str]:
    """Which of ``ids`` the student sees (`_seen_by`); None: a teacher, who sees them all,
    deleted ones included."""
    if student is None:
        return set(ids)
    seen: set[str] = set()
    for lo in range(0, len(ids), batch):
        query = select(Extraction.id).where(Extraction.id.in_(ids[lo:lo + batch]))
        seen.update(session.scalars(_seen_by(query, student)))
    return seen


_SAMPLE_COLUMNS = [getattr(ExtractionSamples, name) for name in SAMPLE_ARRAYS]


def _decode_samples(blobs) -> dict[str, np.ndarray]:
    return {name: decode_array(blob, width)
            for (name, width), blob in zip(SAMPLE_ARRAYS.items(), blobs, strict=True)}


def extraction_samples(session: Session, extraction_id: str) -> dict[str, np.ndarray] | None:
    row = session.get(ExtractionSamples, extraction_id)
    if row is None:
        return None
    return _decode_samples(getattr(row, name) for name in SAMPLE_ARRAYS)


def list_extractions(session: Session, filters: dict, limit: int, offset: int,
                     student: str | None = None):
    """A page of the extractions ``filters`` select among those seen (`_seen_by`)."""
    query = _seen_by(select(Extraction), student)
    for name in EXTRACTION_FILTERS:
        value = filters.get(name)
        if value is not None:
            query = query.where(getattr(Extraction, name) == value)
    total = session.scalar(select(func.count()).select_from(query.subquery()))
    rows = session.scalars(
        query.order_by(Extraction.created_at, Extraction.id).limit(limit).offset(offset)
    ).all()
    return rows, int(total or 0)


def delete_extraction(session: Session, extraction_id: str) -> bool:
    row = session.get(Extraction, extraction_id)
    if row is None:
        return False
    session.delete(row)
    return True


def find_idempotent(session: Session, key: str, route: str) -> IdempotentRequest | None:
    return session.get(IdempotentRequest, (key, route))


def save_idempotent(session: Session, key: str, route: str, fingerprint: str,
                    status_code: int, body: str) -> None:
    session.add(IdempotentRequest(key=key, route=route, fingerprint=fingerprint,
                                  status_code=status_code, body=body))


# -- jobs ------------------------------------------------------------------------------


def add_job(session: Session, params: dict, filter: dict, kind: JobKind = JobKind.LIBRARY,
            grid: dict | None = None) -> Job:
    job = Job(kind=kind, params=params, filter=filter, grid=grid, status=JobState.QUEUED,
              progress=0.0)
    session.add(job)
    session.flush()
    return job


def get_job(session: Session, job_id: str) -> Job | None:
    return session.get(Job, job_id)


def list_jobs(session: Session, status: JobState | None, limit: int, offset: int):
    query = select(Job)
    if status is not None:
        query = query.where(Job.status == status)
    total = session.scalar(select(func.count()).select_from(query.subquery()))
    rows = session.scalars(query.order_by(Job.created_at, Job.id).limit(limit).offset(offset))
    return rows.all(), int(total or 0)


def matching_extraction_ids(session: Session, filter: dict) -> list[str]:
    """Ids of the extractions a job filter selects, in fit order (oldest first)."""
    query = select(Extraction.id)
    for name in EXTRACTION_FILTERS:
        value = filter.get(name)
        if value is not None:
            query = query.where(getattr(Extraction, name) == value)
    if filter.get("ids") is not None:
        query = query.where(Extraction.id.in_(filter["ids"]))
    return list(session.scalars(query.order_by(Extraction.created_at, Extraction.id)))


def recordings(session: Session, ids: list[str], batch: int = 50):
    """(id, group, tooth_frame, arrays) of each extraction, in the order of ``ids``.

    Ids no longer stored (deleted since a job was queued) are left out. One query reads
    ``batch`` extractions with their samples, not two ORM loads each: a job reads
    hundreds. The batch bounds the sample bytes in flight, since a client-side cursor
    (psycopg's) holds a whole result in memory.
    """
    found = {}
    for lo in range(0, len(ids), batch):
        query = (select(Extraction.id, Extraction.group, Extraction.tooth_frame,
                        *_SAMPLE_COLUMNS)
                 .join(ExtractionSamples, ExtractionSamples.extraction_id == Extraction.id)
                 .where(Extraction.id.in_(ids[lo:lo + batch])))
        for ident, group, frame, *blobs in session.execute(query):
            found[ident] = (ident, group, frame, _decode_samples(blobs))
    return [found[ident] for ident in ids if ident in found]


def any_queued_job(session: Session) -> bool:
    """Whether a job waits in the queue."""
    return session.scalar(select(Job.id).where(Job.status == JobState.QUEUED).limit(1)) is not None


def claim_next_job(session: Session, claim: str, executor: str, now) -> str | None:
    """Mark the oldest queued job running under ``claim``; its id, or None.

    On PostgreSQL the row is locked, and rows other dispatchers hold are skipped, so
    dispatchers claiming at the same time take different jobs.
    """
    job_id = session.scalar(select(Job.id).where(Job.status == JobState.QUEUED)
                            .order_by(Job.created_at, Job.id).limit(1)
                            .with_for_update(skip_locked=True))
    if job_id is not None:
        session.execute(update(Job).where(Job.id == job_id, Job.status == JobState.QUEUED)
                        .values(status=JobState.RUNNING, claim=claim, node=None,
                                executor=executor, attempts=Job.attempts + 1, started_at=now,
                                heartbeat_at=now, error=None))
    return job_id


def _claimed(job_id: str, claim: str | None):
    """An UPDATE of the job while it runs under ``claim``."""
    return update(Job).where(Job.id == job_id, Job.claim == claim,
                             Job.status == JobState.RUNNING)


def claimed_job(session: Session, job_id: str, claim: str | None) -> Job | None:
    """The job if it is still running under ``claim``."""
    job = session.get(Job, job_id)
    if job is None or job.claim != claim or job.status != JobState.RUNNING:
        return None
    return job


def lock_job(session: Session, job_id: str) -> None:
    """Hold the job's row until the transaction ends, so that a claim checked next stays
    true while it writes (FOR UPDATE on PostgreSQL; SQLite has one writer at a time)."""
    session.execute(select(Job.id).where(Job.id == job_id).with_for_update())


def give_back_job(session: Session, job_id: str, claim: str) -> None:
    """Put a job back in the queue, its attempt not counted (it was not the job's fault)."""
    session.execute(_claimed(job_id, claim).values(status=JobState.QUEUED, claim=None,
                                                   attempts=Job.attempts - 1))


def requeue_job(session: Session, job_id: str, claim: str | None, error: str) -> None:
    """Put a job whose run was lost back in the queue, with the reason."""
    session.execute(_claimed(job_id, claim).values(status=JobState.QUEUED, claim=None,
                                                   error=error))


def finish_job(session: Session, job_id: str, claim: str | None, state: JobState, now,
               error: str | None = None) -> bool:
    """End a job in ``state`` (failed or cancelled), with the reason when there is one;
    False when it no longer runs under ``claim``."""
    values = {"status": state, "finished_at": now}
    if error is not None:
        values["error"] = error
    return session.execute(_claimed(job_id, claim).values(**values)).rowcount == 1


def succeed_job(session: Session, job: Job, fields: dict, now) -> None:
    """Store a job's result (a `Library`, or a `Sweep` for a sweep) and mark it done."""
    result = (Sweep if job.kind == JobKind.SWEEP else Library)(job_id=job.id, **fields)
    session.add(result)
    session.flush()
    if job.kind == JobKind.SWEEP:
        job.sweep_id = result.id
    else:
        job.library_id = result.id
    job.status, job.progress, job.finished_at = JobState.SUCCEEDED, 1.0, now


def note_job_error(session: Session, job_id: str, claim: str, error: str) -> None:
    """Say why an attempt is about to end, for whoever settles the job next."""
    session.execute(update(Job).where(Job.id == job_id, Job.claim == claim)
                    .values(error=error))


def write_progress(session: Session, job_id: str, claim: str, progress: float,
                   now) -> bool:
    """Record a job's progress (and that it is alive); False when it no longer runs
    under ``claim``."""
    done = session.execute(_claimed(job_id, claim).values(progress=progress, heartbeat_at=now))
    return done.rowcount == 1


def place_job(session: Session, job_id: str, claim: str, node: str, now,
              rerun: bool) -> None:
    """Record the node computing a job; a rerun of the same claim (its node was lost)
    counts another attempt."""
    values = {"node": node, "heartbeat_at": now}
    if rerun:
        values["attempts"] = Job.attempts + 1
    session.execute(_claimed(job_id, claim).values(**values))


def heartbeat_jobs(session: Session, claims: list[str], now) -> None:
    """Record that the jobs running under ``claims`` are alive."""
    session.execute(update(Job).where(Job.claim.in_(claims), Job.status == JobState.RUNNING)
                    .values(heartbeat_at=now))


def cancel_requested(session: Session, job_ids: list[str]) -> set[str]:
    """Those of ``job_ids`` asked to cancel."""
    return set(session.scalars(select(Job.id).where(Job.id.in_(job_ids),
                                                    Job.cancel_requested.is_(True))))


def running_claims(session: Session) -> list[tuple]:
    """``(id, claim, heartbeat_at)`` of every running job."""
    return [tuple(row) for row in session.execute(
        select(Job.id, Job.claim, Job.heartbeat_at).where(Job.status == JobState.RUNNING))]


# -- sweeps ----------------------------------------------------------------------------


def get_sweep(session: Session, sweep_id: str) -> Sweep | None:
    return session.get(Sweep, sweep_id)


def list_sweeps(session: Session, limit: int, offset: int):
    total = session.scalar(select(func.count()).select_from(Sweep))
    rows = session.scalars(select(Sweep).options(defer(Sweep.extraction_ids))
                           .order_by(Sweep.created_at, Sweep.id).limit(limit).offset(offset))
    return list(rows), total


# -- libraries -------------------------------------------------------------------------


def get_library(session: Session, library_id: str) -> Library | None:
    return session.get(Library, library_id)


def list_libraries(session: Session, limit: int, offset: int):
    # The model text is megabytes per library; a listing does not need it.
    query = select(Library).options(defer(Library.model))
    total = session.scalar(select(func.count()).select_from(Library))
    rows = session.scalars(query.order_by(Library.created_at, Library.id)
                           .limit(limit).offset(offset))
    return rows.all(), int(total or 0)


# -- live sessions -----------------------------------------------------------------------


def add_live_session(session: Session, **fields) -> LiveSession:
    row = LiveSession(**fields)
    session.add(row)
    session.flush()
    return row


def active_ros_sessions(session: Session) -> dict[str, dict]:
    """The ROS settings (``LiveSession.ros``) of every active session fed by ROS 2."""
    rows = session.execute(select(LiveSession.id, LiveSession.ros).where(
        LiveSession.state == SessionState.ACTIVE, LiveSession.ros.is_not(None)))
    return {session_id: ros for session_id, ros in rows if ros}


def claim_ros_keys(session: Session, session_id: str, keys: list[str]) -> bool:
    """Hold ``keys`` for the session; False, holding none, when an active session holds
    one of them already (the key's row is its primary key: a concurrent claim waits for
    the first to commit, then fails)."""
    try:
        with session.begin_nested():
            session.execute(insert(LiveSessionRosKey), [
                {"key": key, "session_id": session_id} for key in keys])
    except IntegrityError:
        return False
    return True


def get_live_session(session: Session, session_id: str) -> LiveSession | None:
    return session.get(LiveSession, session_id)


def live_session_by_token(session: Session, token_hash: str
                          ) -> tuple[str, SessionState] | None:
    """``(id, state)`` of the session a session-scoped token (by its hash) belongs to."""
    found = session.execute(select(LiveSession.id, LiveSession.state)
                            .where(LiveSession.token_hash == token_hash)).first()
    return None if found is None else (found[0], SessionState(found[1]))


def list_live_sessions(session: Session, filters: dict, limit: int, offset: int):
    # The event log can be long; a listing does not need it.
    query = select(LiveSession).options(defer(LiveSession.events), defer(LiveSession.summary))
    for name in ("state", "student", "library_id", "tooth", "owner_hash"):
        value = filters.get(name)
        if value is not None:
            query = query.where(getattr(LiveSession, name) == value)
    total = session.scalar(select(func.count()).select_from(query.subquery()))
    rows = session.scalars(query.order_by(LiveSession.created_at, LiveSession.id)
                           .limit(limit).offset(offset))
    return rows.all(), int(total or 0)


def live_session_rows(session: Session, session_id: str, width: int) -> np.ndarray:
    """Every stored sample row of a live session, (n, ``width``) in storage order; the
    rows are as the live wire format has them (``service.live.wire.ROW_WIDTH`` wide)."""
    chunks = session.scalars(select(LiveSessionChunk.rows).where(
        LiveSessionChunk.session_id == session_id).order_by(LiveSessionChunk.id)).all()
    return decode_array(b"".join(chunks), width)


def add_live_session_chunks(session: Session, chunks: list[tuple[str, np.ndarray]]) -> None:
    """Store sample rows as they came: one chunk per ``(session id, rows (n, 15))``, in
    one INSERT for all of them (the live bridge stores every session each second)."""
    if not chunks:
        return
    session.execute(insert(LiveSessionChunk), [
        {"session_id": session_id, "first_seq": int(rows[:, 0].min()),
         "last_seq": int(rows[:, 0].max()), "n_rows": len(rows), "rows": encode_array(rows)}
        for session_id, rows in chunks])


def update_live_session_progress(session: Session,
                                 progress: list[tuple[str, dict, int | None]]) -> None:
    """Record ``(session id, counts, last_seq)`` of active sessions, in one UPDATE by
    primary key for all of them."""
    if not progress:
        return
    session.execute(update(LiveSession), [
        {"id": session_id, "counts": counts, "last_seq": last_seq}
        for session_id, counts, last_seq in progress])


def end_live_session(session: Session, session_id: str, *, ended_at, last_seq: int | None,
                     counts: dict, events: list[dict], summary: dict) -> None:
    """Mark a live session ended, with its final counts, event log and summary; the ROS
    keys it held are free again."""
    session.execute(update(LiveSession).where(LiveSession.id == session_id).values(
        state=SessionState.ENDED, ended_at=ended_at, last_seq=last_seq, counts=counts,
        events=events, summary=summary))
    session.execute(delete(LiveSessionRosKey).where(
        LiveSessionRosKey.session_id == session_id))


def library_prevalence(session: Session, library_id: str) -> dict | None:
    """The prevalence table of a library (a live session's feedback needs it), without
    reading its large model; None when there is no such library."""
    return session.scalar(select(Library.prevalence).where(Library.id == library_id))


def library_groups(session: Session, library_id: str) -> list[str]:
    """The tooth group of each training extraction of a library, in fit order."""
    return session.scalar(select(Library.groups).where(Library.id == library_id)) or []


def live_session_states(session: Session) -> list[tuple[str, SessionState, str | None]]:
    """(id, state, owning instance) of every live session."""
    return [tuple(r) for r in session.execute(
        select(LiveSession.id, LiveSession.state, LiveSession.instance))]


def orphaned_live_sessions(session: Session, alive_since) -> list[str]:
    """Ids of the active live sessions whose instance is none or has not heartbeated
    after ``alive_since`` (stopped or gone): no instance labels them."""
    alive = select(ServiceInstance.name).where(ServiceInstance.heartbeat_at > alive_since)
    return list(session.scalars(select(LiveSession.id).where(
        LiveSession.state == SessionState.ACTIVE,
        or_(LiveSession.instance.is_(None), LiveSession.instance.not_in(alive)))))


def active_live_sessions_of(session: Session, owner_hash: str | None) -> list[str]:
    """Ids of the active live sessions started with the token of hash ``owner_hash``
    (None: on a service without tokens)."""
    return list(session.scalars(select(LiveSession.id).where(
        LiveSession.state == SessionState.ACTIVE,
        LiveSession.owner_hash.is_not_distinct_from(owner_hash))))


def active_sessions_per_instance(session: Session, names: list[str]) -> dict[str, int]:
    """How many active live sessions each of the instances ``names`` labels (an
    instance without any is left out)."""
    return dict(session.execute(
        select(LiveSession.instance, func.count()).where(
            LiveSession.state == SessionState.ACTIVE, LiveSession.instance.in_(names))
        .group_by(LiveSession.instance)).all())


def lock_session_starts(session: Session, owner_hash: str | None) -> None:
    """Hold, until the transaction ends, the right to start a session with the token of
    hash ``owner_hash``, so that of two starts at once only one counts the caller's
    active sessions before the other's is stored. PostgreSQL: an advisory lock; SQLite
    runs one writing transaction at a time already."""
    if session.get_bind().dialect.name == "postgresql":
        session.execute(select(func.pg_advisory_xact_lock(
            func.hashtextextended(f"mdssb-session-starts:{owner_hash or ''}", 0))))


def sessions_owned_by(session: Session, ids: list[str], instance: str,
                      lock: bool = False) -> set[str]:
    """Those of ``ids`` that ``instance`` owns; ``lock`` holds their rows (PostgreSQL) so
    that no other instance takes them over before the transaction ends."""
    query = select(LiveSession.id).where(LiveSession.id.in_(ids),
                                         LiveSession.instance == instance)
    return set(session.scalars(query.with_for_update() if lock else query))


def take_over_session(session: Session, session_id: str, old: str | None, new: str) -> bool:
    """Make ``new`` the owner of an active session if ``old`` still owns it.

    One conditional UPDATE: of two instances taking the same session over, the second
    finds the owner changed (PostgreSQL re-reads a row it waited for) and changes nothing.
    """
    result = session.execute(
        update(LiveSession)
        .where(LiveSession.id == session_id, LiveSession.state == SessionState.ACTIVE,
               LiveSession.instance.is_not_distinct_from(old))
        .values(instance=new)
        .execution_options(synchronize_session=False))
    return result.rowcount == 1


# -- service instances -------------------------------------------------------------------


def add_instance(session: Session, name: str, api_url: str, endpoints: list[str],
                 now) -> ServiceInstance:
    row = ServiceInstance(name=name, api_url=api_url, endpoints=endpoints, started_at=now,
                   heartbeat_at=now)
    session.add(row)
    session.flush()
    return row


def get_instance(session: Session, name: str) -> ServiceInstance | None:
    return session.get(ServiceInstance, name)


def live_instance_names(session: Session, since) -> set[str]:
    """Names of the instances that heartbeated after ``since``."""
    return set(session.scalars(select(ServiceInstance.name)
                               .where(ServiceInstance.heartbeat_at > since)))


def live_instances(session: Session, names: list[str], since) -> list[ServiceInstance]:
    """The rows of the instances ``names`` that heartbeated after ``since``."""
    return list(session.scalars(select(ServiceInstance).where(
        ServiceInstance.name.in_(names), ServiceInstance.heartbeat_at > since)))


def lock_instance(session: Session, name: str) -> None:
    """Hold the row of instance ``name`` (if any) until the transaction ends."""
    session.execute(select(ServiceInstance.name).where(ServiceInstance.name == name)
                    .with_for_update())


def heartbeat_instance(session: Session, name: str, now) -> bool:
    """Record that ``name`` is alive; False when its row is gone."""
    result = session.execute(update(ServiceInstance).where(ServiceInstance.name == name)
                             .values(heartbeat_at=now)
                             .execution_options(synchronize_session=False))
    return result.rowcount == 1


def clear_instances(session: Session, api_url: str, stale_before) -> list[ServiceInstance]:
    """Delete, and return, the rows of instances that are gone: heartbeat before
    ``stale_before``, or at ``api_url`` (one address has one process listening at a
    time, so an earlier row there is an earlier process)."""
    rows = list(session.scalars(select(ServiceInstance).where(
        or_(ServiceInstance.heartbeat_at < stale_before, ServiceInstance.api_url == api_url))))
    if rows:
        session.execute(delete(ServiceInstance)
                        .where(ServiceInstance.name.in_([r.name for r in rows]))
                        .execution_options(synchronize_session=False))
    return rows


def delete_instance(session: Session, name: str) -> None:
    session.execute(delete(ServiceInstance).where(ServiceInstance.name == name)
                    .execution_options(synchronize_session=False))
