"""Where the live threads spend their time: seconds per stage (``busy`` in GET /v1/live)."""

from __future__ import annotations

import math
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


class Load:
    """How busy a loop is and how long its input waits, over the last ``window_s``.

    ``duty`` is the fraction of wall time the loop spent working rather than waiting for
    input, averaged exponentially over the window; ``lag_s`` the longest wait of an input
    between its arrival and the loop taking it, within the window. Both are read by
    other threads; each is one float, replaced whole.
    """

    def __init__(self, window_s: float = 5.0, now: float | None = None):
        self.window_s = window_s
        self.duty = 0.0
        self._at = time.monotonic() if now is None else now
        self._lags: list[tuple[float, float]] = []  # (when, lag), newest last
        self.lag_s = 0.0

    def waited(self, lag_s: float, now: float) -> None:
        """Inputs were taken at ``now``, the oldest ``lag_s`` after it arrived."""
        # A sliding-window maximum: each kept lag is larger than every later one.
        lags = self._lags
        while lags and lags[-1][1] <= lag_s:
            lags.pop()
        lags.append((now, lag_s))
        while now - lags[0][0] > self.window_s:
            lags.pop(0)
        self.lag_s = lags[0][1]

    def add(self, busy_s: float, now: float) -> None:
        """A pass ended at ``now`` after ``busy_s`` of work."""
        elapsed = max(now - self._at, busy_s, 1e-6)
        self._at = now
        keep = math.exp(-elapsed / self.window_s)
        # The busy fraction of this pass, weighted by how long the pass lasted.
        self.duty = self.duty * keep + (busy_s / elapsed) * (1.0 - keep)
