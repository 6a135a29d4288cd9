"""Where the live threads spend their time: seconds per stage (``busy`` in GET /v1/live)."""

from __future__ import annotations

import time
from contextlib import contextmanager

#: The stages timed, in the order GET /v1/live lists them.
BUSY_STAGES = ("decode_s", "label_s", "publish_s", "feedback_s", "store_s")


class Busy(dict):
    """Seconds spent per stage (`BUSY_STAGES`) since start."""

    def __init__(self):
        super().__init__(dict.fromkeys(BUSY_STAGES, 0.0))

    @contextmanager
    def timed(self, stage: str):
        """Add the time spent in the ``with`` block to ``stage``."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self[stage] += time.perf_counter() - start
