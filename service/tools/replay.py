"""A training rig in software: streams recordings into live sessions over Zenoh.

`Rig` is the rig side of SPEC 5 with nothing but eclipse-zenoh in client mode, what
the tests and benchmarks use to drive the service from another process. `rehearse`
and ``mdssb replay`` stream a recording as a student's session through the client
SDK, in real time or faster, printing labels and feedback as they arrive, for
rehearsing a class.
"""

from __future__ import annotations

import json
import sys
import threading
import time

import numpy as np
import zenoh


def rows_of(e, first_seq: int = 0) -> np.ndarray:
    """The ``mdssb.sample.v1`` rows (seq, t, position, quaternion, force, torque) of a
    recording with ``t``, ``position``, ``quaternion``, ``force`` and ``torque``."""
    seq = np.arange(first_seq, first_seq + len(e.t), dtype=np.float64)
    return np.column_stack([seq, e.t, e.position, e.quaternion, e.force, e.torque])


def client_config(endpoint: str) -> zenoh.Config:
    """Client mode, one explicit endpoint, no multicast scouting."""
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return config


def paced(t, batch: int, speed: float):
    """``(lo, hi)`` of each batch of samples, each once its last sample is due.

    A rig sends a message once its last sample has been measured: at ``speed`` x real
    time from the first sample (0: no waiting).
    """
    t = np.asarray(t, dtype=np.float64)
    started = time.monotonic()
    for lo in range(0, len(t), batch):
        hi = min(lo + batch, len(t))
        if speed > 0:
            time.sleep(max(0.0, started + (t[hi - 1] - t[0]) / speed - time.monotonic()))
        yield lo, hi


class Rig:
    """One Zenoh client session streaming one or more live sessions.

    Parameters
    ----------
    endpoint : str
        Where the service listens, e.g. ``tcp/127.0.0.1:7447`` (the ``endpoints`` of
        ``POST /v1/sessions``).
    """

    def __init__(self, endpoint: str):
        self.session = zenoh.open(client_config(endpoint))
        self._lock = threading.Lock()
        self.received: dict[str, list[tuple[float, object]]] = {}
        self._subscribers = []
        self._publishers = {}

    def listen(self, session_id: str) -> None:
        """Collect the session's labels and feedback, with the time each arrived."""
        for what in ("labels", "feedback"):
            key = f"mdssb/sessions/{session_id}/{what}"
            self.received.setdefault(key, [])
            self._subscribers.append(self.session.declare_subscriber(key, self._collect))

    def _collect(self, sample) -> None:
        # Only store here: a Zenoh callback must not call back into Zenoh.
        arrived = time.time()
        with self._lock:
            self.received[str(sample.key_expr)].append((arrived, sample.payload.to_bytes()))

    def publisher(self, session_id: str):
        key = f"mdssb/sessions/{session_id}/samples"
        if key not in self._publishers:
            # BLOCK: a sample waits for room on the link rather than being dropped.
            publisher = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK)
            deadline = time.monotonic() + 10
            while not publisher.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            self._publishers[key] = publisher
        return self._publishers[key]

    def send(self, session_id: str, payload: bytes) -> None:
        self.publisher(session_id).put(payload)

    def stream(self, session_id: str, rows: np.ndarray, batch: int = 5,
               speed: float = 1.0) -> list[float]:
        """Send rows in batches, paced at ``speed`` x real time (0: no pacing).

        Returns the wall time each batch was sent, one entry per row (its batch's).
        """
        sent = np.zeros(len(rows))
        for lo, hi in paced(rows[:, 1], batch, speed):
            self.send(session_id, np.ascontiguousarray(rows[lo:hi], dtype="<f8").tobytes())
            sent[lo:hi] = time.time()
        return sent.tolist()

    def events(self, session_id: str, what: str = "labels") -> list[tuple[float, dict]]:
        """Events received so far, flattened, each with its arrival time."""
        with self._lock:
            messages = list(self.received.get(f"mdssb/sessions/{session_id}/{what}", []))
        out = []
        for arrived, payload in messages:
            value = json.loads(payload)
            out.extend((arrived, e) for e in (value if isinstance(value, list) else [value]))
        return out

    def wait_for(self, session_id: str, event_type: str, timeout: float = 30.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(e["type"] == event_type for _, e in self.events(session_id)):
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        for publisher in self._publishers.values():
            publisher.undeclare()
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self.session.close()


class EventPrinter:
    """Prints a live session's events as they arrive (called off Zenoh's threads)."""

    def __init__(self, t0: float, out=sys.stdout, feedback_every_s: float = 5.0):
        self.t0 = t0
        self.out = out
        self.feedback_every_s = feedback_every_s
        self.segments = 0
        self._last_feedback = -np.inf
        self._lock = threading.Lock()

    def __call__(self, event: dict) -> None:
        with self._lock:
            line = self._line(event)
            if line:
                print(line, file=self.out, flush=True)

    def _line(self, event: dict) -> str | None:
        kind = event.get("type")
        if kind == "segment":
            self.segments += 1
            cluster = event["cluster"]
            label = "no cluster close enough" if cluster < 0 else f"cluster {cluster}"
            return f"  {event['t_end'] - self.t0:5.1f} s  window {event['segment']:3d}: {label}"
        if kind == "primitive":
            return (f"  {event['t_end'] - self.t0:5.1f} s  primitive {event['primitive']} "
                    f"({event['kind']}) from {event['t_start'] - self.t0:.1f} s")
        if kind == "feedback":
            if event["seconds"] - self._last_feedback < self.feedback_every_s:
                return None
            self._last_feedback = event["seconds"]
            return f"  feedback at {event['seconds']:.0f} s: {event['summary']}"
        if kind in ("gap", "duplicate", "rejected"):
            return f"  {kind}: {json.dumps(event)}"
        return None


def rehearse(client, *, library_id: str, tooth: int, student: str, recording,
             tooth_frame=None, speed: float = 1.0, batch: int = 5, out=sys.stdout):
    """Stream ``recording`` as a live session and print what comes back.

    Parameters
    ----------
    client : mdssb_client.Client
    library_id, tooth, student
        As for ``POST /v1/sessions``.
    recording
        Anything with ``t``, ``position``, ``quaternion``, ``force`` and ``torque``.
    tooth_frame : mapping, optional
        The tooth's pose in the sensor frame, as recorded with the samples; without it
        the samples are labelled in the sensor's axes.
    speed : float
        1 streams in real time; 2 twice as fast.
    batch : int
        Samples per message (5: a message every 50 ms, as a rig sends them).

    Returns
    -------
    The session's final state (``mdssb_client`` model), after it was ended.
    """
    from mdssb_client import StudentSession

    if not speed > 0:
        raise ValueError(f"speed: must be positive, got {speed!r}")
    t = np.asarray(recording.t, dtype=np.float64)
    arrays = [np.asarray(getattr(recording, name), dtype=np.float64)
              for name in ("position", "quaternion", "force", "torque")]
    printer = EventPrinter(float(t[0]), out)
    extra = {} if tooth_frame is None else {"tooth_frame": dict(tooth_frame)}
    with StudentSession(client, library_id=library_id, tooth=tooth, student=student,
                        on_event=printer, **extra) as session:
        session.start()
        for lo, hi in paced(t, batch, speed):
            session.send(t[lo:hi], *(a[lo:hi] for a in arrays))
        final = session.end()
    counts = final.counts if isinstance(final.counts, dict) else final.counts.model_dump()
    print(f"\nSession {final.id} ended: {printer.segments} windows labelled, "
          + ", ".join(f"{counts.get(k, 0)} {k}" for k in ("stored", "duplicates", "gaps",
                                                           "rejected", "primitives")),
          file=out)
    sentences = (final.feedback or {}).get("sentences", [])
    if sentences:
        print("Feedback for the student:", file=out)
        for sentence in sentences:
            print(f"  {sentence}", file=out)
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
    with Client(args.url, token=args.token) as client:
        try:
            if args.csv:
                if args.tooth is None:
                    print("mdssb replay: --tooth is needed with --csv", file=sys.stderr)
                    return 2
                with open(args.csv, "rb") as f:
                    body = f.read()
                recording = parse_csv(body, {
                    "tooth": str(args.tooth), "operator": args.student,
                    "operator_level": "student", "successful": "true",
                    **({"tooth_frame": args.tooth_frame} if args.tooth_frame else {})})
                tooth = args.tooth
            else:
                stored = client.extraction(args.extraction)
                recording = client.samples(args.extraction)
                tooth = args.tooth or stored.tooth
                if tooth_frame is None and stored.tooth_frame is not None:
                    frame = stored.tooth_frame
                    tooth_frame = frame if isinstance(frame, dict) else frame.model_dump()
            rehearse(client, library_id=args.library, tooth=tooth, student=args.student,
                     recording=recording, tooth_frame=tooth_frame, speed=args.speed)
        except (UploadError, OSError) as e:
            print(f"mdssb replay: {args.csv}: {e}", file=sys.stderr)
            return 1
        except MDSSBError as e:
            print(f"mdssb replay: {e}", file=sys.stderr)
            return 1
    return 0
