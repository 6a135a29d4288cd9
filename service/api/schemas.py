"""Request and response shapes of the REST API (docs/api.md), separate from the tables."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Annotated, Generic, Literal, TypeVar

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

from service.jobs.params import Representation, stored_grid
from service.store.states import JobKind, JobState, SessionState

T = TypeVar("T")


def _values(enum: type[StrEnum]):
    """The enum's values as a `Literal`: the OpenAPI document lists them inline."""
    return Literal[tuple(member.value for member in enum)]


JobStatus = _values(JobState)
JobKindName = _values(JobKind)
SessionStateName = _values(SessionState)


class Page(BaseModel, Generic[T]):
    items: list[T]
    total: int


class ToothOut(BaseModel):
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


class ToothFrame(BaseModel):
    position: list[float]
    quaternion: list[float]


_Finite = Annotated[float, Field(allow_inf_nan=False)]


class ToothFrameIn(BaseModel):
    """The tooth's pose in the sensor frame: metres, and a w, x, y, z quaternion."""

    model_config = ConfigDict(extra="forbid", strict=True)

    position: list[_Finite] = Field(min_length=3, max_length=3)
    quaternion: list[_Finite] = Field(min_length=4, max_length=4)


class ExtractionOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: str
    tooth: int
    group: str
    jaw: str
    operator: str
    operator_level: Literal["expert", "student"]
    successful: bool
    specimen: str
    notes: str
    tooth_frame: ToothFrame | None
    n_samples: int
    duration_s: float
    created_at: datetime


class SamplesOut(BaseModel):
    t: list[float]
    position: list[list[float]]
    quaternion: list[list[float]]
    force: list[list[float]]
    torque: list[list[float]]


class FeaturesOut(BaseModel):
    channels: list[str]
    fs: float
    values: list[list[float]]


class Health(BaseModel):
    status: str
    detail: str | None = None


# -- libraries -------------------------------------------------------------------------


class LibrarySummary(BaseModel):
    id: str
    job_id: str
    created_at: datetime
    params: dict
    n_extractions: int
    n_primitives: int
    m_sim: float
    kinds: list[str]


class LibraryInstance(BaseModel):
    """One occurrence of a primitive: samples ``[start, end)`` of a training extraction."""

    extraction_id: str
    extraction_index: int
    start: int
    end: int


class EvidenceWarning(BaseModel):
    code: str
    message: str
    group: str | None = None
    primitive: int | None = None


class LibraryPrimitive(BaseModel):
    id: int
    name: str = Field(description='what people call it: kind and order, "twist 1"')
    labels: list[int] = Field(description="its cluster sequence (for researchers)")
    kind: str
    length: int
    n_instances: int
    duration_s: dict[str, float]
    energy_share: dict[str, float]
    mean_curve: list[list[float]]
    spread: list[list[float]]
    instances: list[LibraryInstance]


class LibraryOut(BaseModel):
    id: str
    job_id: str
    created_at: datetime
    params: dict
    extraction_ids: list[str | None] = Field(
        description="the training extractions in order; null: one the caller does not see "
                    "(another student's)")
    groups: list[str]
    m_sim: float
    m_sim_search: dict | None
    stability: dict | None
    n_clusters: int
    cluster_sizes: list[int]
    channels: list[str]
    channel_labels: dict[str, str] = Field(
        description="what each channel means anatomically, in the tooth frame")
    preprocessing: dict | None
    primitives: list[LibraryPrimitive]
    warnings: list[EvidenceWarning] = Field(
        description="where the library's evidence is thin (mdssb.analysis."
                    "evidence_warnings): too few recordings, one tooth group, a primitive "
                    "with few instances, an interval wider than its share")


class _Shares(BaseModel):
    groups: list[str]
    values: list[list[float]]
    ci_low: list[list[float]]
    ci_high: list[list[float]]
    unexplained: list[float] | None = Field(
        default=None, description="per group, the share of its samples no primitive "
                                  "explains (null: a library stored before it was reported)")
    unexplained_ci_low: list[float] | None = None
    unexplained_ci_high: list[float] | None = None
    n_extractions: list[int]
    n_samples: list[int]
    confidence: float
    n_bootstrap: int


class MovementTable(_Shares):
    """Share of each tooth group's samples the primitives of each movement kind explain
    together: ``values[g][m]`` for ``movements[m]``."""

    movements: list[str]


class PrevalenceTable(_Shares):
    """Share of each tooth group's samples each primitive explains: ``values[g][p]``."""

    primitives: list[int]
    by_movement: MovementTable | None = Field(
        default=None, description="the same with the primitives of one kind together "
                                  "(null: a library stored before it was reported)")


class OccurrenceTable(BaseModel):
    """Share of each primitive's instances in each tooth group: ``values[p][g]``."""

    groups: list[str]
    primitives: list[int]
    counts: list[list[int]]
    values: list[list[float]]
    unexplained: list[float] | None = Field(
        default=None, description="per group, the share of its samples no primitive "
                                  "explains (null: a library stored before it was reported)")


class FourierTable(BaseModel):
    """Fourier + KDE baseline per tooth group and channel: ``density[g][c][f]``."""

    groups: list[str]
    channels: list[str]
    frequency_hz: list[float]
    frequency_rad_s: list[float]
    density: list[list[list[float]]]
    magnitude: list[list[list[float]]]
    peak_hz: list[list[float | None]]
    peak_rad_s: list[list[float | None]]
    n_components: list[list[int]]


class PrimitiveSpan(BaseModel):
    primitive: int
    start: int
    end: int


class ExtractionLabels(BaseModel):
    """Segment labels (-1: no cluster) and primitive spans (sample indices, end exclusive)."""

    library_id: str
    extraction_id: str
    source: Literal["training", "predicted"]
    l_seg: int
    n_samples: int
    segment_labels: list[int]
    primitive_spans: list[PrimitiveSpan]


class SweepScores(BaseModel):
    """One grid point of a sweep and its scores (see `mdssb.sweep`)."""

    l_seg: int
    m_sim: float | Literal["auto"]
    q: float
    representation: Representation = Field(
        default="shape", description="what the clustering compared (a sweep stored before "
                                     "the representation axis existed: shape)")
    m_sim_used: float = Field(description="the threshold used (the chosen one for auto)")
    n_clusters: int
    n_primitives: int
    kinds: list[str] = Field(description="each primitive's kind")
    explained: float = Field(description="share of samples a primitive explains")
    compactness: float | None = Field(
        description="mean MSE of clustered segments to their cluster, over m_sim (lower: "
                    "tighter); null when no segment is clustered")
    stability: float | None = Field(
        description="mean adjusted Rand index of the labels over bootstrap resamples; "
                    "null with n_bootstrap 0")


class SweepSummary(BaseModel):
    id: str
    job_id: str
    params: dict
    grid: Annotated[dict, BeforeValidator(stored_grid)]
    created_at: datetime


class SweepOut(SweepSummary):
    n_extractions: int
    rows: list[SweepScores]


class Me(BaseModel):
    """Who the bearer token is: what the web view asks first, to know what to offer."""

    role: Literal["admin", "researcher", "student", "session"] | None = Field(
        description="the token's role; null when no token was sent (and the service asks "
                    "for one: `auth`)")
    name: str | None = Field(description="the token's name (MDSSB_TOKENS); null for a "
                                          "session's token, without a token, and "
                                          "without tokens")
    session_id: str | None = Field(description="the live session a session token is of; "
                                               "null for any other caller")
    auth: bool = Field(description="whether the service asks for tokens; false: everyone "
                                   "is admin, on loopback only")
