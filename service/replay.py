"""A training rig in software: streams recordings into live sessions over Zenoh.

The rig side of SPEC 5 with nothing but eclipse-zenoh in client mode: what
`mdssb replay` uses to rehearse a class, and what the tests and benchmarks use to
drive the service from another process.
"""

from __future__ import annotations

import json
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
        start, t0 = time.time(), rows[0, 1]
        for i in range(0, len(rows), batch):
            part = rows[i:i + batch]
            if speed > 0:
                due = start + (part[-1, 1] - t0) / speed
                pause = due - time.time()
                if pause > 0:
                    time.sleep(pause)
            self.send(session_id, np.ascontiguousarray(part, dtype="<f8").tobytes())
            sent[i:i + batch] = time.time()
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
