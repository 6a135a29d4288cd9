"""Handing the memory the C allocator keeps free back to the system, once a minute.

glibc's malloc keeps what a process frees for reuse, in one arena per thread that
allocated. A service whose threads take turns at large, short-lived allocations (an
upload's arrays, a second of a class's samples, a job's answer) holds the high-water
mark of each arena for good, and its RSS creeps up over a day of classes although
Python holds nothing more. `malloc_trim` returns the free pages of every arena; it
costs milliseconds. On other C libraries there is nothing to call and this does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import threading

log = logging.getLogger("mdssb")

#: Seconds between two trims.
TRIM_S = 60.0


def _malloc_trim():
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
        return None if libc is None else libc.malloc_trim
    except (OSError, AttributeError):  # not glibc
        return None


_TRIM = _malloc_trim()


def trim() -> bool:
    """Return the allocator's free memory to the system now; False when there is no
    glibc to ask."""
    if _TRIM is None:
        return False
    _TRIM(0)
    return True


class Trimmer:
    """Call `trim` every `TRIM_S` seconds on a thread of its own, until `stop`."""

    def __init__(self):
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        if _TRIM is None:
            return
        self._thread = threading.Thread(target=self._run, name="mdssb-trim", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    def _run(self) -> None:
        while not self._stop.wait(TRIM_S):
            try:
                trim()
            except Exception:  # never worth ending the service for
                log.exception("malloc_trim failed")
