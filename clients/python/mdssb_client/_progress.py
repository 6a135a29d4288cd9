"""A text progress bar for waiting on a job, on stderr by default."""

from __future__ import annotations

import sys
from typing import TextIO


class ProgressBar:
    """One line redrawn in place on a terminal; elsewhere (a log, a notebook's captured
    stderr) a line per status change or tenth of progress, so logs stay short.

    Parameters
    ----------
    label : str
        Shown before the bar, e.g. the job id.
    stream : file-like, True or False
        Where to write: True for ``sys.stderr``, False for nowhere.
    width : int
        Characters of the bar.
    """

    def __init__(self, label: str, stream: TextIO | bool = True, width: int = 30):
        if stream is True:
            stream = sys.stderr
        self.stream = stream or None
        self.label, self.width = label, width
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty())
        self._last: tuple[str, int] | None = None
        self._drawn = False

    def update(self, fraction: float, status: str, note: str = "") -> None:
        if self.stream is None:
            return
        fraction = min(max(float(fraction or 0.0), 0.0), 1.0)
        filled = round(fraction * self.width)
        line = (f"{self.label} [{'#' * filled}{'-' * (self.width - filled)}] "
                f"{fraction:4.0%} {status}{' ' + note if note else ''}")
        tenth = int(fraction * 10)
        if self.tty:
            self.stream.write("\r" + line.ljust(79))
            self._drawn = True
        elif self._last != (status, tenth):
            self.stream.write(line + "\n")
        self._last = (status, tenth)
        self.stream.flush()

    def close(self) -> None:
        if self.stream is not None and self.tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False
