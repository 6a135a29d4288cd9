"""Python client of the MDSSB analysis service.

``Client`` (blocking) and ``AsyncClient`` (asyncio) make the REST calls and answer with
typed models; ``StudentSession`` streams a live session over Zenoh (the ``live`` extra).
Errors are subclasses of ``MDSSBError``.
"""

from ._version import __version__
from .client import AsyncClient, Client
from .errors import (
    AuthError,
    Conflict,
    ConnectionFailed,
    JobFailed,
    MDSSBError,
    NotFound,
    RateLimited,
    ServerError,
    ValidationFailed,
    WaitTimeout,
)
from .live import StudentSession
from .models import (
    Counts,
    EvidenceWarning,
    Extraction,
    Features,
    Fourier,
    Health,
    Instance,
    Job,
    Labels,
    Library,
    LibrarySummary,
    LiveStatus,
    MovementPrevalence,
    Occurrence,
    Page,
    Prevalence,
    Primitive,
    PrimitiveSpan,
    RosSource,
    Samples,
    SessionCreated,
    SessionState,
    SessionSummary,
    Sweep,
    SweepScores,
    SweepSummary,
    Tooth,
    ToothFrame,
)

__all__ = [
    "AsyncClient", "AuthError", "Client", "Conflict", "ConnectionFailed", "Counts",
    "EvidenceWarning", "Extraction", "Features", "Fourier", "Health", "Instance", "Job",
    "JobFailed", "Labels", "Library", "LibrarySummary", "LiveStatus", "MDSSBError",
    "MovementPrevalence", "NotFound", "Occurrence", "Page", "Prevalence", "Primitive",
    "PrimitiveSpan", "RateLimited", "RosSource", "Samples", "ServerError", "SessionCreated",
    "SessionState", "SessionSummary", "StudentSession", "Sweep", "SweepScores",
    "SweepSummary", "Tooth", "ToothFrame", "ValidationFailed", "WaitTimeout", "__version__",
]
