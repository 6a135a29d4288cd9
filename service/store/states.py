"""The states of what the service stores, as enums of the strings the tables hold.

Kept apart from the tables (`service.store.models`) so that code without database work,
such as the live session core, can name a state without importing SQLAlchemy.
"""

from __future__ import annotations

from enum import StrEnum


class JobState(StrEnum):
    """Where a job is: queued, then running, then one of the three final states."""

    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"

    @property
    def final(self) -> bool:
        return self in (JobState.SUCCEEDED, JobState.FAILED, JobState.CANCELLED)


class JobKind(StrEnum):
    """What a job computes: one library, or a sweep over a grid of parameters."""

    LIBRARY = "library"
    SWEEP = "sweep"


class SessionState(StrEnum):
    """A live session is active while it takes samples, then ended for good."""

    ACTIVE = "active"
    ENDED = "ended"
