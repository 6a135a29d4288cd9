"""The service's one Zenoh session: where it listens, the samples it takes, what it sends.

`Transport` opens the session from the settings (``MDSSB_ZENOH_*``, docs/operations.md),
subscribes to every session's samples (`wire.SAMPLES_KEYS`) and publishes a session's
labels and feedback on its keys (`wire.session_key`). Its `drain` runs on a thread of
its own and blocks on the subscriber's bounded FIFO channel, moving every message to
an unbounded in-process queue, `inbox`, at once, so Zenoh's channel never fills and
drops. Nothing here runs inside a Zenoh callback.
"""

from __future__ import annotations

import json
import logging
import queue
import socket
import time

import zenoh

from service.live.timing import Busy
from service.live.wire import SAMPLES_KEYS, session_key

log = logging.getLogger("mdssb.live")

#: Slots of the subscriber's channel; the drain thread empties it continuously.
CHANNEL_CAPACITY = 65_536


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on at the moment (for port 0 in endpoints, and tests)."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def resolve_endpoints(endpoints: str) -> list[str]:
    """The listen endpoints, with a port of 0 replaced by a free port.

    Zenoh itself would listen on an ephemeral port but does not tell which, and a
    rig has to know where to connect.
    """
    out = []
    for endpoint in filter(None, (e.strip() for e in endpoints.split(","))):
        protocol, _, address = endpoint.partition("/")
        host, _, port = address.rpartition(":")
        if protocol in ("tcp", "udp") and port == "0":
            endpoint = f"{protocol}/{host}:{free_port(host.strip('[]'))}"
        out.append(endpoint)
    return out


def zenoh_config(mode: str, listen: list[str], connect: list[str],
                 multicast: bool = False) -> zenoh.Config:
    """A Zenoh configuration from the service's settings."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(connect))
    config.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast)))
    return config


class Transport:
    """The Zenoh session of one service process.

    Parameters
    ----------
    settings : Settings
        ``zenoh_mode``, ``zenoh_listen``, ``zenoh_connect``, ``zenoh_multicast``.
    busy : Busy
        Where the time spent publishing is added up (``publish_s``).
    """

    def __init__(self, settings, busy: Busy):
        self.settings = settings
        self.busy = busy
        #: The listen endpoints, ports resolved: where rigs connect.
        self.endpoints: list[str] = []
        #: ``(key, payload, arrival time.monotonic())`` of every message taken.
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._session: zenoh.Session | None = None
        self._subscriber = None

    def open(self) -> None:
        """Open the session, listening on `endpoints` (raises RuntimeError if it cannot)."""
        s = self.settings
        self.endpoints = resolve_endpoints(s.zenoh_listen)
        connect = [e.strip() for e in s.zenoh_connect.split(",") if e.strip()]
        try:
            self._session = zenoh.open(zenoh_config(s.zenoh_mode, self.endpoints, connect,
                                                    s.zenoh_multicast))
        except zenoh.ZError as e:
            raise RuntimeError(f"MDSSB_ZENOH_LISTEN / MDSSB_ZENOH_CONNECT: the Zenoh session "
                               f"could not open ({e})") from None

    def subscribe(self) -> None:
        """Take every session's samples, for `drain` to move to `inbox`."""
        self._subscriber = self._session.declare_subscriber(
            SAMPLES_KEYS, zenoh.handlers.FifoChannel(CHANNEL_CAPACITY))

    def drain(self) -> None:
        """Move messages from the subscriber to `inbox` until the session closes."""
        while True:
            try:
                sample = self._subscriber.recv()
            except zenoh.ZError:  # the session closed
                return
            self.inbox.put((str(sample.key_expr), sample.payload.to_bytes(), time.monotonic()))

    def publish(self, session_id: str, channel: str, payload) -> None:
        """Send ``payload`` as JSON on a session's ``labels`` or ``feedback`` key; nothing
        for an empty payload."""
        if not payload or self._session is None:
            return
        try:
            with self.busy.timed("publish_s"):
                self._session.put(session_key(session_id, channel), json.dumps(payload),
                                  encoding=zenoh.Encoding.APPLICATION_JSON,
                                  congestion_control=zenoh.CongestionControl.BLOCK)
        except zenoh.ZError:
            log.warning("could not publish %s of session %s", channel, session_id)

    def close(self) -> None:
        """Close the session (an open one hangs exit); ends `drain`."""
        if self._session is not None:
            self._session.close()

    @property
    def is_open(self) -> bool:
        return self._session is not None and not self._session.is_closed()
