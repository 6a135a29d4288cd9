"""``mdssb replay``: a stored extraction or a CSV recording, streamed as a student's live
session through the client SDK, in real time or faster, printing labels and feedback as
they arrive, for rehearsing a class (`rehearse`; ``mdssb demo`` streams its student
with it too).
"""

from __future__ import annotations

import json
import sys
import textwrap
import threading

import numpy as np

from mdssb import SAMPLE_ARRAYS
from service.tools.rig import paced


class EventPrinter:
    """Prints a live session's events as a teacher reads them, in time order.

    Primitive instances by name once complete, a progress line every
    ``progress_every_s`` of labelled motion, and feedback when what it says changed
    (its ``new``). An instance is reported when the run of its last cluster closes, a
    little after it ended, so every line waits ``hold_s`` of session time and the lines
    come out sorted by the session time they are about. Called off Zenoh's threads;
    `flush` prints what is left.
    """

    def __init__(self, t0: float, out=sys.stdout, progress_every_s: float = 5.0,
                 hold_s: float = 3.0):
        self.t0 = t0
        self.out = out
        self.progress_every_s = progress_every_s
        self.hold_s = hold_s
        self.segments = 0
        self._next_progress = progress_every_s
        self._held: list[tuple[float, int, str]] = []
        self._order = 0  # keeps lines of one time in arrival order
        self._latest = 0.0  # session time of the latest window labelled
        self._advised = False  # the tooth's recommendation is printed once
        self._lock = threading.Lock()

    def __call__(self, event: dict) -> None:
        with self._lock:
            at, line = self._line(event)
            if line:
                self._order += 1
                self._held.append((at, self._order, line))
            self._print_until(at - self.hold_s)

    def flush(self) -> None:
        """Print every line still held."""
        with self._lock:
            self._print_until(np.inf)

    def _print_until(self, at: float) -> None:
        self._held.sort()
        while self._held and self._held[0][0] <= at:
            print(self._held.pop(0)[2], file=self.out, flush=True)

    def _line(self, event: dict) -> tuple[float, str | None]:
        kind = event.get("type")
        if kind == "segment":
            self.segments += 1
            at = self._latest = event["t_end"] - self.t0
            if at < self._next_progress:
                return at, None
            self._next_progress = (at // self.progress_every_s + 1) * self.progress_every_s
            return at, f"  {at:5.1f} s  {self.segments} windows of motion labelled"
        if kind == "primitive":
            at = event["t_end"] - self.t0
            name = event.get("name") or f"primitive {event['primitive']}"
            start = event["t_start"] - self.t0
            return at, f"  {at:5.1f} s  {name}, from {start:.1f} s to {at:.1f} s"
        if kind == "feedback":
            at = event["seconds"]
            # The final report is the summary `rehearse` prints once at the end.
            if not event.get("new", True) or event.get("final"):
                return at, None
            lines = [f"  {at:5.1f} s  feedback: {event['summary']}"]
            if not self._advised and event.get("sentences"):
                self._advised = True
                lines.insert(0, f"  {at:5.1f} s  advice: {event['sentences'][0]}")
            return at, "\n".join(lines)
        # Problems with the samples carry no session time: they belong to the latest.
        at = self._latest
        if kind == "gap":
            return at, (f"  {at:5.1f} s  gap: samples {event['from_seq']}-{event['to_seq']} "
                        "did not arrive")
        if kind == "duplicate":
            return at, f"  {at:5.1f} s  {_samples(event['count'])} arrived twice (dropped)"
        if kind == "rejected":
            reasons = "; ".join(event.get("reasons", []))
            return at, (f"  {at:5.1f} s  {_samples(event['count'])} refused"
                        + (f": {reasons}" if reasons else ""))
        return at, None


def _samples(n: int) -> str:
    return f"{n} sample{'' if n == 1 else 's'}"


def rehearse(client, *, library_id: str, tooth: int, student: str | None, recording,
             tooth_frame=None, speed: float = 1.0, batch: int = 5, out=sys.stdout,
             zenoh_config=None):
    """Stream ``recording`` as a live session and print what comes back.

    Parameters
    ----------
    client : mdssb_client.Client
    library_id, tooth, student
        As for ``POST /v1/sessions`` (``student`` None: a student token's own).
    recording
        Anything with ``t``, ``position``, ``quaternion``, ``force`` and ``torque``.
    tooth_frame : mapping, mdssb_client.ToothFrame or (position, quaternion), optional
        The tooth's pose in the sensor frame, as recorded with the samples; without it
        the samples are labelled in the sensor's axes.
    speed : float
        1 streams in real time; 2 twice as fast.
    batch : int
        Samples per message (5: a message every 50 ms, as a rig sends them).
    zenoh_config : str, optional
        The rig's Zenoh configuration file (`StudentSession`'s ``zenoh_config``).

    Returns
    -------
    mdssb_client.SessionState
        The session's final state, after it was ended.
    """
    from mdssb_client import StudentSession

    if not speed > 0:
        raise ValueError(f"speed: must be positive, got {speed!r}")
    columns = [np.asarray(getattr(recording, name), dtype=np.float64)
               for name in SAMPLE_ARRAYS]
    t = columns[0]
    printer = EventPrinter(float(t[0]), out)
    extra = {} if tooth_frame is None else {"tooth_frame": tooth_frame}
    with StudentSession(client, library_id=library_id, tooth=tooth, student=student,
                        on_event=printer, zenoh_config=zenoh_config, **extra) as session:
        session.start()
        for lo, hi in paced(t, batch, speed):
            session.send(*(column[lo:hi] for column in columns))
        final = session.end()
    printer.flush()
    counts = final.counts
    print(f"\nSession {final.id} ended: {printer.segments} windows labelled, "
          f"{counts.stored} samples stored, {counts.primitives} primitive instances; "
          f"{counts.duplicates} duplicate, {counts.missing} missing and {counts.rejected} "
          "refused samples", file=out)
    summary = (final.feedback or {}).get("summary")
    if summary:
        print("Feedback for the student:", file=out)
        print(textwrap.fill(summary, width=88, initial_indent="  ",
                            subsequent_indent="  "), file=out)
    return final


def run(args) -> int:
    """``mdssb replay``: a stored extraction or a CSV file, as a live session."""
    from mdssb_client import Client, MDSSBError

    from service.ingest import UploadError, parse_csv

    try:
        tooth_frame = json.loads(args.tooth_frame) if args.tooth_frame else None
    except ValueError as e:
        print(f"mdssb replay: --tooth-frame: not JSON ({e})", file=sys.stderr)
        return 2
    # Without a token everyone is a teacher, who names the student; a student's token
    # names its own.
    student = args.student or (None if args.token else "replay")
    with Client(args.url, token=args.token) as client:
        try:
            if args.csv:
                if args.tooth is None:
                    print("mdssb replay: --tooth is needed with --csv", file=sys.stderr)
                    return 2
                with open(args.csv, "rb") as f:
                    body = f.read()
                recording = parse_csv(body, {
                    "tooth": str(args.tooth), "operator": student or "replay",
                    "operator_level": "student", "successful": "true",
                    **({"tooth_frame": args.tooth_frame} if args.tooth_frame else {})})
                tooth = args.tooth
            else:
                stored = client.extraction(args.extraction)
                recording = client.samples(args.extraction)
                tooth = args.tooth or stored.tooth
                if tooth_frame is None:
                    tooth_frame = stored.tooth_frame
            rehearse(client, library_id=args.library, tooth=tooth, student=student,
                     recording=recording, tooth_frame=tooth_frame, speed=args.speed,
                     zenoh_config=args.zenoh_config)
        except (UploadError, OSError) as e:
            print(f"mdssb replay: {args.csv}: {e}", file=sys.stderr)
            return 1
        except ValueError as e:  # the SDK refused the --zenoh-config file
            print(f"mdssb replay: --zenoh-config: {e}", file=sys.stderr)
            return 2
        except MDSSBError as e:
            print(f"mdssb replay: {e}", file=sys.stderr)
            return 1
    return 0
