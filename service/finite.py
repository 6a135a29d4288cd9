"""Numbers fit for JSON, which has no NaN and no infinity."""

from __future__ import annotations

import math


def finite(value):
    """``value`` with every NaN and infinity in it replaced by None (dicts, lists and
    tuples are looked into; a tuple comes back as a list)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite(v) for v in value]
    return value
