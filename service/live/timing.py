"""Where the live threads spend their time: seconds per stage (``busy`` in GET /v1/live)."""

from __future__ import annotations

import math
import time
from collections import deque
from contextlib import contextmanager

import numpy as np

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
    input, averaged exponentially over the window; ``lag_s`` the 99th percentile, over
    the inputs taken within the window, of their wait between arrival and the loop
    taking them (each input of a pass counted at its oldest's wait), so that one late
    pass, a pause of the host, does not make it. Both are read by other threads.
    """

    def __init__(self, window_s: float = 5.0, now: float | None = None):
        self.window_s = window_s
        self.duty = 0.0
        self._at = time.monotonic() if now is None else now
        self._lags: deque[tuple[float, float, int]] = deque()  # (when, lag, inputs)

    @property
    def lag_s(self) -> float:
        passes = list(self._lags)  # one copy: the loop appends meanwhile
        if not passes:
            return 0.0
        lags = np.array([lag for _, lag, _ in passes])
        order = np.argsort(lags)
        counts = np.cumsum(np.array([n for _, _, n in passes])[order])
        return float(lags[order][np.searchsorted(counts, 0.99 * counts[-1])])

    def waited(self, lag_s: float, now: float, inputs: int = 1) -> None:
        """``inputs`` were taken at ``now``, the oldest ``lag_s`` after it arrived."""
        if inputs > 0:
            self._lags.append((now, lag_s, inputs))
        while self._lags and now - self._lags[0][0] > self.window_s:
            self._lags.popleft()

    def add(self, busy_s: float, now: float) -> None:
        """A pass ended at ``now`` after ``busy_s`` of work."""
        elapsed = max(now - self._at, busy_s, 1e-6)
        self._at = now
        keep = math.exp(-elapsed / self.window_s)
        # The busy fraction of this pass, weighted by how long the pass lasted.
        self.duty = self.duty * keep + (busy_s / elapsed) * (1.0 - keep)
