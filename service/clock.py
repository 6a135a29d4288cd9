"""The service's one clock for stored timestamps: timezone-aware UTC."""

from __future__ import annotations

from datetime import UTC, datetime


def now() -> datetime:
    """The current time in UTC, as every stored timestamp is."""
    return datetime.now(UTC)
