"""Database tables (docs/data.md). Schemas for the API live in `service.api.schemas`."""

from __future__ import annotations

import uuid
from datetime import UTC, datetime
from enum import StrEnum

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    TypeDecorator,
)
from sqlalchemy import Enum as SAEnum
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from service import clock
from service.store.states import JobKind, JobState, SessionState

# Named constraints make migrations reproducible across SQLite and PostgreSQL.
NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def new_id() -> str:
    return uuid.uuid4().hex


class UTCDateTime(TypeDecorator):
    """A timezone-aware UTC timestamp on every backend (SQLite keeps no time zone)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value, dialect):
        if value is not None and value.tzinfo is None:
            raise ValueError("timestamps must be timezone-aware")
        return value

    def process_result_value(self, value, dialect):
        if value is not None and value.tzinfo is None:
            return value.replace(tzinfo=UTC)
        return value


def _states(enum: type[StrEnum]) -> SAEnum:
    """A column of an enum's values, stored as plain strings (VARCHAR(16), no CHECK and
    no database enum type, as the migrations made it)."""
    return SAEnum(enum, native_enum=False, length=16, create_constraint=False,
                  values_callable=lambda members: [m.value for m in members])


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class Extraction(Base):
    """One recording's metadata; its samples are in `ExtractionSamples`."""

    __tablename__ = "extractions"

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    tooth: Mapped[int] = mapped_column(Integer)
    group: Mapped[str] = mapped_column(String(16), index=True)
    jaw: Mapped[str] = mapped_column(String(8))
    operator: Mapped[str] = mapped_column(String(200), index=True)
    operator_level: Mapped[str] = mapped_column(String(16))
    successful: Mapped[bool] = mapped_column(Boolean)
    specimen: Mapped[str] = mapped_column(String(200), default="")
    notes: Mapped[str] = mapped_column(Text, default="")
    tooth_frame: Mapped[dict | None] = mapped_column(JSON, nullable=True)
    n_samples: Mapped[int] = mapped_column(Integer)
    duration_s: Mapped[float] = mapped_column(Float)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=clock.now)

    samples: Mapped[ExtractionSamples] = relationship(
        back_populates="extraction", cascade="all, delete-orphan", passive_deletes=True,
        lazy="raise",
    )

    __table_args__ = (Index("ix_extractions_level_successful", "operator_level", "successful"),)


class ExtractionSamples(Base):
    """The samples of one extraction, as little-endian float64 bytes (lossless)."""

    __tablename__ = "extraction_samples"

    extraction_id: Mapped[str] = mapped_column(
        ForeignKey("extractions.id", ondelete="CASCADE"), primary_key=True)
    t: Mapped[bytes] = mapped_column(LargeBinary)
    position: Mapped[bytes] = mapped_column(LargeBinary)
    quaternion: Mapped[bytes] = mapped_column(LargeBinary)
    force: Mapped[bytes] = mapped_column(LargeBinary)
    torque: Mapped[bytes] = mapped_column(LargeBinary)

    extraction: Mapped[Extraction] = relationship(back_populates="samples")


class IdempotentRequest(Base):
    """The stored answer to a request sent with an ``Idempotency-Key`` header."""

    __tablename__ = "idempotent_requests"

    key: Mapped[str] = mapped_column(String(200), primary_key=True)
    route: Mapped[str] = mapped_column(String(64), primary_key=True)
    fingerprint: Mapped[str] = mapped_column(String(64))
    status_code: Mapped[int] = mapped_column(Integer)
    body: Mapped[str] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=clock.now)


class Job(Base):
    """An MDSSB run over a filter of the library. The table is the queue."""

    __tablename__ = "jobs"

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    #: "library" (one MDSSB fit, result in `Library`) or "sweep" (a grid, in `Sweep`).
    kind: Mapped[JobKind] = mapped_column(_states(JobKind), default=JobKind.LIBRARY,
                                          server_default=JobKind.LIBRARY.value)
    status: Mapped[JobState] = mapped_column(_states(JobState), default=JobState.QUEUED,
                                             index=True)
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    params: Mapped[dict] = mapped_column(JSON)
    filter: Mapped[dict] = mapped_column(JSON)
    #: A sweep's grid: lists of l_seg, m_sim, q and representation (none in a grid
    #: stored before that axis: ["shape"]).
    grid: Mapped[dict | None] = mapped_column(JSON, nullable=True)
    library_id: Mapped[str | None] = mapped_column(String(32), nullable=True)
    sweep_id: Mapped[str | None] = mapped_column(String(32), nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    executor: Mapped[str | None] = mapped_column(String(64), nullable=True)
    #: The claim: a token naming the dispatcher and the attempt that own the job while it
    #: runs. Its column is "worker", the name of the REST field that shows it.
    claim: Mapped[str | None] = mapped_column("worker", String(200), nullable=True)
    #: Where the attempt computes when that is not the claimant's host: a Dask worker.
    node: Mapped[str | None] = mapped_column(String(200), nullable=True)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=clock.now)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    heartbeat_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)


class Library(Base):
    """The result of a succeeded job; immutable, written in one transaction with the job."""

    __tablename__ = "libraries"

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    job_id: Mapped[str] = mapped_column(ForeignKey("jobs.id"), unique=True)
    params: Mapped[dict] = mapped_column(JSON)
    extraction_ids: Mapped[list] = mapped_column(JSON)
    groups: Mapped[list] = mapped_column(JSON)
    #: `MDSSB.to_dict()` of the fitted model, training labels included.
    model: Mapped[str] = mapped_column(Text)
    prevalence: Mapped[dict] = mapped_column(JSON)
    occurrence: Mapped[dict] = mapped_column(JSON)
    fourier: Mapped[dict] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=clock.now)


class Sweep(Base):
    """The result of a succeeded sweep job: one scored row per grid point."""

    __tablename__ = "sweeps"

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    job_id: Mapped[str] = mapped_column(ForeignKey("jobs.id"), unique=True)
    params: Mapped[dict] = mapped_column(JSON)
    grid: Mapped[dict] = mapped_column(JSON)
    extraction_ids: Mapped[list] = mapped_column(JSON)
    rows: Mapped[list] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=clock.now)


class ServiceInstance(Base):
    """A running service process: where its rigs connect, and that it is alive."""

    __tablename__ = "instances"

    name: Mapped[str] = mapped_column(String(200), primary_key=True)
    #: The instance's own base URL, for requests another instance forwards to it.
    api_url: Mapped[str] = mapped_column(String(500))
    #: Its Zenoh listen endpoints: the ones its sessions' rigs connect to.
    endpoints: Mapped[list] = mapped_column(JSON)
    started_at: Mapped[datetime] = mapped_column(UTCDateTime, default=clock.now)
    heartbeat_at: Mapped[datetime] = mapped_column(UTCDateTime, default=clock.now)


class LiveSession(Base):
    """A student's live session (docs/live.md); its samples are in `LiveSessionChunk`."""

    __tablename__ = "live_sessions"

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_id)
    library_id: Mapped[str] = mapped_column(ForeignKey("libraries.id"), index=True)
    tooth: Mapped[int] = mapped_column(Integer)
    group: Mapped[str] = mapped_column(String(16))
    student: Mapped[str] = mapped_column(String(200), index=True)
    tooth_frame: Mapped[dict | None] = mapped_column(JSON, nullable=True)
    lookahead_s: Mapped[float] = mapped_column(Float)
    state: Mapped[SessionState] = mapped_column(_states(SessionState),
                                                default=SessionState.ACTIVE, index=True)
    #: sha256 of the session-scoped token; the token itself is shown once.
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    #: sha256 of the token that started it (None: an open service, or a teacher's
    #: session from before the per-caller limits).
    owner_hash: Mapped[str | None] = mapped_column(String(64), nullable=True, index=True)
    last_seq: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    counts: Mapped[dict] = mapped_column(JSON, default=dict)
    #: Labels, primitives and feedback, written when the session ends.
    summary: Mapped[dict | None] = mapped_column(JSON, nullable=True)
    events: Mapped[list | None] = mapped_column(JSON, nullable=True)
    extraction_id: Mapped[str | None] = mapped_column(String(32), nullable=True)
    #: A session fed by ROS 2 (docs/ros2.md): ``pose_key``, ``wrench_key``,
    #: ``pose_type``, ``frame_id``; None when its rig sends ``mdssb.sample.v1`` rows.
    ros: Mapped[dict | None] = mapped_column(JSON, nullable=True)
    #: The `ServiceInstance` that labels the session while it is active.
    instance: Mapped[str | None] = mapped_column(String(200), nullable=True, index=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=clock.now)
    ended_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)


class LiveSessionRosKey(Base):
    """A ROS 2 key an active session takes its samples from (docs/ros2.md): one session
    at a time per key, held by the primary key, released when the session ends."""

    __tablename__ = "live_session_ros_keys"

    key: Mapped[str] = mapped_column(String(200), primary_key=True)
    session_id: Mapped[str] = mapped_column(
        ForeignKey("live_sessions.id", ondelete="CASCADE"), index=True)


class LiveSessionChunk(Base):
    """Samples of a live session as stored in one batch: ``mdssb.sample.v1`` rows."""

    __tablename__ = "live_session_chunks"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    session_id: Mapped[str] = mapped_column(
        ForeignKey("live_sessions.id", ondelete="CASCADE"), index=True)
    first_seq: Mapped[int] = mapped_column(BigInteger)
    last_seq: Mapped[int] = mapped_column(BigInteger)
    n_rows: Mapped[int] = mapped_column(Integer)
    #: little-endian float64, 15 per row (seq, t, position, quaternion, force, torque)
    rows: Mapped[bytes] = mapped_column(LargeBinary)
