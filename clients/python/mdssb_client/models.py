"""Typed answers of the service's REST API (its ``docs/api.md``).

Every model keeps fields it does not know (``extra="allow"``), so a newer service that
adds fields does not break an older client; they are reachable as attributes and in
``model_dump()``.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, Generic, TypeVar

from pydantic import BaseModel, ConfigDict, Field

T = TypeVar("T")


class Model(BaseModel):
    """Base of every answer: unknown fields are kept, not refused."""

    model_config = ConfigDict(extra="allow", populate_by_name=True)


class Page(Model, Generic[T]):
    """One page of a list: ``items`` and the ``total`` across all pages."""

    items: list[T]
    total: int


class Health(Model):
    status: str
    detail: str | None = None


class Tooth(Model):
    """Reference data of one FDI tooth code, with the movement taught for it."""

    fdi: int
    quadrant: int
    position: int
    permanent: bool
    group: str
    jaw: str
    side: str
    name: str
    roots: str
    movement: str
    direction: str
    in_table: bool


class ToothFrame(Model):
    """The tooth's pose in the sensor frame: metres and a ``w, x, y, z`` quaternion."""

    position: list[float]
    quaternion: list[float]


class Extraction(Model):
    """A stored recording's metadata."""

    id: str
    tooth: int
    group: str
    jaw: str
    operator: str
    operator_level: str
    successful: bool
    specimen: str = ""
    notes: str = ""
    tooth_frame: ToothFrame | None = None
    n_samples: int
    duration_s: float
    created_at: datetime | None = None
    replayed: bool = Field(default=False, description="an upload's answer only: True when "
                           "its Idempotency-Key had stored the recording before, not now")


class Samples(Model):
    """A recording's samples: ``t`` (T,), ``position`` (T, 3), ``quaternion`` (T, 4, w x y
    z), ``force`` (T, 3), ``torque`` (T, 3).

    numpy float64 arrays when numpy is importable (read from the binary answer, bit for
    bit), nested lists of floats otherwise (JSON round-trips float64 exactly too).
    """

    model_config = ConfigDict(extra="allow", arbitrary_types_allowed=True)

    t: Any
    position: Any
    quaternion: Any
    force: Any
    torque: Any

    def __len__(self) -> int:
        return len(self.t)


class Features(Model):
    """Preprocessed features on the 100 Hz grid: ``values[sample][channel]``."""

    channels: list[str]
    fs: float
    values: list[list[float]]


class Job(Model):
    """An MDSSB run over a filter of the library."""

    id: str
    kind: str = Field(default="library", description="library or sweep")
    status: str = Field(description="queued, running, succeeded, failed or cancelled")
    progress: float = 0.0
    params: dict[str, Any] = Field(default_factory=dict)
    filter: dict[str, Any] = Field(default_factory=dict)
    grid: dict[str, Any] | None = None
    library_id: str | None = None
    sweep_id: str | None = None
    error: str | None = None
    executor: str | None = Field(default=None, description="process or dask")
    worker: str | None = None
    node: str | None = Field(default=None, description="the Dask worker that computes it")
    attempts: int = 0
    created_at: datetime | None = None
    started_at: datetime | None = None
    finished_at: datetime | None = None

    @property
    def done(self) -> bool:
        """The job has reached a final state (succeeded, failed or cancelled)."""
        return self.status in ("succeeded", "failed", "cancelled")


class LibrarySummary(Model):
    """A library as lists show it."""

    id: str
    job_id: str
    created_at: datetime | None = None
    params: dict[str, Any] = Field(default_factory=dict)
    n_extractions: int
    n_primitives: int
    m_sim: float
    kinds: list[str] = Field(default_factory=list)


class Instance(Model):
    """One occurrence of a primitive: samples ``[start, end)`` of a training extraction."""

    extraction_id: str
    extraction_index: int
    start: int
    end: int


class Primitive(Model):
    """A movement primitive: its cluster label sequence, kind, instances and mean curve."""

    id: int
    name: str = Field(default="", description='what people call it: kind and order, '
                      '"twist 1" (empty from a service that does not name primitives)')
    labels: list[int] = Field(description="its cluster sequence (for researchers)")
    kind: str
    length: int
    n_instances: int
    duration_s: dict[str, float] = Field(default_factory=dict)
    energy_share: dict[str, float] = Field(default_factory=dict)
    mean_curve: list[list[float]] = Field(default_factory=list)
    spread: list[list[float]] = Field(default_factory=list)
    instances: list[Instance] = Field(default_factory=list)


class SweepScores(Model):
    """One point of a sweep's grid and its scores."""

    l_seg: int
    m_sim: float | str
    q: float
    representation: str = Field(
        default="shape", description="what the clustering compared: shape, spectrum, "
        "shape+level or spectrum+level (shape from a service without the choice)")
    m_sim_used: float
    n_clusters: int
    n_primitives: int
    kinds: list[str] = Field(default_factory=list)
    explained: float
    compactness: float | None = None
    stability: float | None = None


class SweepSummary(Model):
    """A sweep as lists show it."""

    id: str
    job_id: str
    params: dict[str, Any] = Field(default_factory=dict)
    grid: dict[str, Any] = Field(default_factory=dict)
    created_at: datetime | None = None


class Sweep(SweepSummary):
    """The result of a succeeded sweep job: one scored row per grid point."""

    n_extractions: int
    rows: list[SweepScores]


class EvidenceWarning(Model):
    """Where a library's evidence is thin: a ``code``, a ``message`` to show, and the
    ``group`` or ``primitive`` it is about."""

    code: str
    message: str
    group: str | None = None
    primitive: int | None = None


class Library(Model):
    """The result of a succeeded job: clusters, primitives and how they were found."""

    id: str
    job_id: str
    created_at: datetime | None = None
    params: dict[str, Any] = Field(default_factory=dict)
    extraction_ids: list[str | None] = Field(
        description="the training extractions in order; None: one this caller does not see")
    groups: list[str]
    m_sim: float
    m_sim_search: dict[str, Any] | None = None
    stability: dict[str, Any] | None = None
    n_clusters: int
    cluster_sizes: list[int] = Field(default_factory=list)
    channels: list[str] = Field(default_factory=list)
    channel_labels: dict[str, str] = Field(
        default_factory=dict, description="what each channel means anatomically")
    preprocessing: dict[str, Any] | None = None
    primitives: list[Primitive]
    warnings: list[EvidenceWarning] = Field(
        default_factory=list, description="where the library's evidence is thin")

    def primitive(self, primitive_id: int) -> Primitive:
        """The primitive with this id (KeyError if there is none)."""
        for p in self.primitives:
            if p.id == primitive_id:
                return p
        raise KeyError(primitive_id)


class _Shares(Model):
    groups: list[str]
    values: list[list[float | None]]
    ci_low: list[list[float | None]]
    ci_high: list[list[float | None]]
    unexplained: list[float | None] | None = Field(
        default=None, description="per group, the share of its samples no primitive "
                                  "explains (None from a library stored before)")
    unexplained_ci_low: list[float | None] | None = None
    unexplained_ci_high: list[float | None] | None = None
    n_extractions: list[int] = Field(default_factory=list)
    n_samples: list[int] = Field(default_factory=list)
    confidence: float | None = None
    n_bootstrap: int | None = None


class MovementPrevalence(_Shares):
    """Share of each tooth group's samples the primitives of each movement kind explain
    together: ``values[g][m]`` for ``movements[m]``."""

    movements: list[str]


class Prevalence(_Shares):
    """Share of each tooth group's samples each primitive explains: ``values[g][p]``, with
    bootstrap confidence intervals (None where a value is undefined), the unexplained
    share, and the same by movement kind (``by_movement``)."""

    primitives: list[int]
    by_movement: MovementPrevalence | None = None

    def value(self, group: str, primitive: int) -> float | None:
        """``values[g][p]`` by group name and primitive id."""
        return self.values[self.groups.index(group)][self.primitives.index(primitive)]


class Occurrence(Model):
    """Share of each primitive's instances in each tooth group: ``values[p][g]``."""

    groups: list[str]
    primitives: list[int]
    counts: list[list[int]]
    values: list[list[float | None]]
    unexplained: list[float | None] | None = None


class Fourier(Model):
    """The Fourier + KDE baseline per tooth group and channel: ``density[g][c][f]``."""

    groups: list[str]
    channels: list[str]
    frequency_hz: list[float]
    frequency_rad_s: list[float]
    density: list[list[list[float | None]]]
    magnitude: list[list[list[float | None]]] = Field(default_factory=list)
    peak_hz: list[list[float | None]] = Field(default_factory=list)
    peak_rad_s: list[list[float | None]] = Field(default_factory=list)
    n_components: list[list[int]] = Field(default_factory=list)


class PrimitiveSpan(Model):
    """A primitive's instance in an extraction: samples ``[start, end)``."""

    primitive: int
    start: int
    end: int


class Labels(Model):
    """Segment labels (-1: no cluster close enough) and primitive spans of an extraction."""

    library_id: str
    extraction_id: str
    source: str = Field(description="training (the library was built from it) or predicted")
    l_seg: int
    n_samples: int
    segment_labels: list[int]
    primitive_spans: list[PrimitiveSpan]


class Counts(Model):
    """What a live session has received so far."""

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


class RosSource(Model):
    """The ROS 2 keys a session takes its samples from (docs/ros2.md): the keys Zenoh's
    ROS 2 bridge puts the rig's pose and wrench topics on."""

    pose_key: str
    wrench_key: str
    pose_type: str = "geometry_msgs/msg/PoseStamped"
    frame_id: str | None = None


class SessionSummary(Model):
    """A live session as lists show it."""

    id: str
    library_id: str
    tooth: int
    group: str
    student: str
    state: str = Field(description="active or ended")
    lookahead_s: float = 1.0
    last_seq: int | None = None
    samples_key: str
    labels_key: str
    feedback_key: str
    extraction_id: str | None = None
    ros: RosSource | None = Field(default=None, description="the ROS 2 keys it takes its "
                                                            "samples from; None: its rig "
                                                            "sends them to samples_key")
    created_at: datetime | None = None
    ended_at: datetime | None = None


class SessionCreated(SessionSummary):
    """The answer to starting a session: its keys, a token for it alone, and the Zenoh
    endpoints where the service listens."""

    token: str
    endpoints: list[str] = Field(default_factory=list)
    sealing: str | None = Field(
        default=None, description="mdssb.sealed.v1 when every payload is sealed with the "
                                  "token; None: plain")


class SessionState(SessionSummary):
    """A session's state: counts, ``last_seq`` (highest sequence number stored), labels
    (``segment_labels`` and ``primitives``), the latest feedback, and the ``endpoints``
    of the service instance that labels it (empty once it has ended, and when the service
    does not name them)."""

    endpoints: list[str] = Field(default_factory=list)
    resume_from: int | None = Field(
        default=None, description="an active session's first seq a resumed rig sends "
                                  "from; None from a service that does not say (then "
                                  "last_seq + 1) and once ended")
    counts: Counts = Field(default_factory=Counts)
    labels: dict[str, Any] = Field(default_factory=dict)
    feedback: dict[str, Any] | None = None


class LiveStatus(Model):
    """The service's live bridge: where rigs connect and what it has taken and refused."""

    mode: str
    endpoints: list[str]
    instance: str | None = None
    active_sessions: int = 0
    stats: dict[str, int] = Field(default_factory=dict)
    busy: dict[str, float] = Field(default_factory=dict)
    lag_s: float = 0.0
