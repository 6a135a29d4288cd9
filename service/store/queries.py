"""Every database query of the service, in one place."""

from __future__ import annotations

import numpy as np
from sqlalchemy import delete, func, or_, select, update
from sqlalchemy.orm import Session, defer

from service.ingest import Upload, decode_array, encode_array
from service.live.wire import ROW_WIDTH
from service.store.models import (
    Extraction,
    ExtractionSamples,
    IdempotentRequest,
    Instance,
    Job,
    Library,
    LiveSession,
    LiveSessionChunk,
    Sweep,
)

EXTRACTION_FILTERS = ("tooth", "group", "jaw", "operator", "operator_level", "successful")


def add_extraction(session: Session, upload: Upload) -> Extraction:
    meta = upload.metadata()
    row = Extraction(
        tooth=meta["tooth"], group=meta["group"], jaw=meta["jaw"], operator=meta["operator"],
        operator_level=meta["operator_level"], successful=meta["successful"],
        specimen=meta["specimen"], notes=meta["notes"], tooth_frame=meta["tooth_frame"],
        n_samples=upload.n_samples, duration_s=upload.duration_s,
    )
    row.samples = ExtractionSamples(
        t=encode_array(upload.t), position=encode_array(upload.position),
        quaternion=encode_array(upload.quaternion), force=encode_array(upload.force),
        torque=encode_array(upload.torque),
    )
    session.add(row)
    session.flush()
    return row


def get_extraction(session: Session, extraction_id: str) -> Extraction | None:
    return session.get(Extraction, extraction_id)


#: The sample arrays of an extraction and the values in each of their rows.
_SAMPLE_WIDTHS = {"t": 1, "position": 3, "quaternion": 4, "force": 3, "torque": 3}
_SAMPLE_COLUMNS = [getattr(ExtractionSamples, name) for name in _SAMPLE_WIDTHS]


def _decode_samples(blobs) -> dict[str, np.ndarray]:
    return {name: decode_array(blob, width)
            for (name, width), blob in zip(_SAMPLE_WIDTHS.items(), blobs, strict=True)}


def extraction_samples(session: Session, extraction_id: str) -> dict[str, np.ndarray] | None:
    row = session.get(ExtractionSamples, extraction_id)
    if row is None:
        return None
    return _decode_samples(getattr(row, name) for name in _SAMPLE_WIDTHS)


def list_extractions(session: Session, filters: dict, limit: int, offset: int):
    query = select(Extraction)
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


def add_job(session: Session, params: dict, filter: dict, kind: str = "library",
            grid: dict | None = None) -> Job:
    job = Job(kind=kind, params=params, filter=filter, grid=grid, status="queued",
              progress=0.0)
    session.add(job)
    session.flush()
    return job


def get_job(session: Session, job_id: str) -> Job | None:
    return session.get(Job, job_id)


def list_jobs(session: Session, status: str | None, limit: int, offset: int):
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


def get_live_session(session: Session, session_id: str) -> LiveSession | None:
    return session.get(LiveSession, session_id)


def live_session_by_token(session: Session, token_hash: str) -> str | None:
    """The id of the session a session-scoped token (by its hash) belongs to."""
    return session.scalar(select(LiveSession.id).where(LiveSession.token_hash == token_hash))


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


def live_session_rows(session: Session, session_id: str) -> np.ndarray:
    """Every stored sample row of a live session (n, 15), in storage order."""
    chunks = session.scalars(select(LiveSessionChunk.rows).where(
        LiveSessionChunk.session_id == session_id).order_by(LiveSessionChunk.id)).all()
    return decode_array(b"".join(chunks), ROW_WIDTH)


def live_session_states(session: Session) -> list[tuple[str, str, str | None]]:
    """(id, state, owning instance) of every live session."""
    return [tuple(r) for r in session.execute(
        select(LiveSession.id, LiveSession.state, LiveSession.instance))]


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
        .where(LiveSession.id == session_id, LiveSession.state == "active",
               LiveSession.instance.is_not_distinct_from(old))
        .values(instance=new)
        .execution_options(synchronize_session=False))
    return result.rowcount == 1


# -- service instances -------------------------------------------------------------------


def add_instance(session: Session, name: str, api_url: str, endpoints: list[str],
                 now) -> Instance:
    row = Instance(name=name, api_url=api_url, endpoints=endpoints, started_at=now,
                   heartbeat_at=now)
    session.add(row)
    session.flush()
    return row


def get_instance(session: Session, name: str) -> Instance | None:
    return session.get(Instance, name)


def live_instance_names(session: Session, since) -> set[str]:
    """Names of the instances that heartbeated after ``since``."""
    return set(session.scalars(select(Instance.name).where(Instance.heartbeat_at > since)))


def heartbeat_instance(session: Session, name: str, now) -> bool:
    """Record that ``name`` is alive; False when its row is gone."""
    result = session.execute(update(Instance).where(Instance.name == name)
                             .values(heartbeat_at=now)
                             .execution_options(synchronize_session=False))
    return result.rowcount == 1


def clear_instances(session: Session, api_url: str, stale_before) -> list[Instance]:
    """Delete, and return, the rows of instances that are gone: heartbeat before
    ``stale_before``, or at ``api_url`` (one address has one process listening at a
    time, so an earlier row there is an earlier process)."""
    rows = list(session.scalars(select(Instance).where(
        or_(Instance.heartbeat_at < stale_before, Instance.api_url == api_url))))
    if rows:
        session.execute(delete(Instance).where(Instance.name.in_([r.name for r in rows]))
                        .execution_options(synchronize_session=False))
    return rows


def delete_instance(session: Session, name: str) -> None:
    session.execute(delete(Instance).where(Instance.name == name)
                    .execution_options(synchronize_session=False))
