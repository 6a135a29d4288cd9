"""The service's one Zenoh session: where it listens, the samples it takes, what it sends.

`Transport` opens the session from the settings (``MDSSB_ZENOH_*``, docs/operations.md),
subscribes to every session's samples (`wire.SAMPLES_KEYS`) and publishes a session's
labels and feedback on its keys (`wire.session_key`). Its `drain` runs on a thread of
its own and blocks on the subscriber's bounded FIFO channel, moving every message to
an unbounded in-process queue, `inbox`, at once, so Zenoh's channel never fills and
drops. `publish` only queues; `send`, on a thread of its own too, puts what is queued,
so a peer that stops reading can never hold up the labelling.

The ROS 2 keys of sessions fed through Zenoh's ROS 2 bridge (`listen_ros`, docs/ros2.md)
are subscribed one key each, so nothing else on a shared router comes in; a message on
one is put in `inbox` by a Zenoh callback, the only code that runs in one here (a put
into an unbounded queue, which never waits and never calls Zenoh).
"""

from __future__ import annotations

import json
import logging
import queue
import socket
import threading
import time
from pathlib import Path

import zenoh

from service.live.sealing import Seal
from service.live.timing import Busy
from service.live.wire import ALL_KEYS, MAX_PAYLOAD_BYTES, SAMPLES_KEYS, session_key

log = logging.getLogger("mdssb.live")

#: Slots of the subscriber's channel; the drain thread empties it continuously.
CHANNEL_CAPACITY = 65_536
#: Messages waiting to be sent: seconds of every session's events at 300 sessions.
OUTBOX_CAPACITY = 16_384
#: The default largest Zenoh message taken in (``MDSSB_ZENOH_MAX_MESSAGE_BYTES``): the
#: largest payload read, with room for a seal and Zenoh's framing. Zenoh's own default
#: is 1 GiB, and it buffers a message whole before anything can look at its size.
MAX_MESSAGE_BYTES = MAX_PAYLOAD_BYTES + 64 * 1024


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
        if protocol in ("tcp", "udp", "tls") and port == "0":
            endpoint = f"{protocol}/{host}:{free_port(host.strip('[]'))}"
        out.append(endpoint)
    return out


#: Zenoh's own keys that the service's settings set, and which setting sets each.
OWN_KEYS = {"mode": "MDSSB_ZENOH_MODE", "listen/endpoints": "MDSSB_ZENOH_LISTEN",
            "connect/endpoints": "MDSSB_ZENOH_CONNECT",
            "scouting/multicast/enabled": "MDSSB_ZENOH_MULTICAST",
            "transport/link/rx/max_message_size": "MDSSB_ZENOH_MAX_MESSAGE_BYTES"}


def zenoh_config(mode: str, listen: list[str], connect: list[str], multicast: bool = False,
                 *, max_message_bytes: int = MAX_MESSAGE_BYTES,
                 base: str | Path | None = None) -> zenoh.Config:
    """A Zenoh configuration from the service's settings, over the Zenoh configuration
    file ``base`` (``MDSSB_ZENOH_CONFIG``: authentication, access control, TLS) if given.

    The keys of `OWN_KEYS` come from the settings alone (an empty ``listen`` listens
    nowhere); a file that sets one of them otherwise is refused with a ValueError naming
    the setting, rather than silently overridden. Shared memory is always off: a payload
    a peer on the same host hands over in shared memory bypasses ``max_message_bytes``.
    """
    own = {"mode": mode, "listen/endpoints": listen, "connect/endpoints": connect,
           "scouting/multicast/enabled": bool(multicast),
           "transport/link/rx/max_message_size": max_message_bytes}
    config = zenoh.Config() if base is None else _config_file(base, own)
    for key, value in {**own, "transport/shared_memory/enabled": False}.items():
        config.insert_json5(key, json.dumps(value))
    return config


def _config_file(path: str | Path, own: dict) -> zenoh.Config:
    """The Zenoh configuration in ``path``, refused if it sets one of ``own`` otherwise."""
    try:
        config = zenoh.Config.from_file(str(path))
    except zenoh.ZError as e:
        raise ValueError(f"MDSSB_ZENOH_CONFIG: {path} is not a Zenoh configuration "
                         f"({e})") from None
    default = zenoh.Config()
    for key, value in own.items():
        given = json.loads(config.get_json(key))
        if given != json.loads(default.get_json(key)) and given != value:
            raise ValueError(f"MDSSB_ZENOH_CONFIG: {path} sets {key} to {json.dumps(given)}, "
                             f"which the service sets from {OWN_KEYS[key]} "
                             f"({json.dumps(value)}): set {OWN_KEYS[key]} instead")
    return config


def forward_without_blocking(config: zenoh.Config) -> None:
    """Send every session message to other Zenoh nodes with DROP congestion control,
    whatever its publisher asked for.

    A rig publishes its samples with BLOCK, and a router forwards a message with its
    own congestion control: to a peer that subscribed to the same keys and stopped
    reading, each forwarded sample would wait for room (up to Zenoh's
    ``wait_before_close``, 5 s), and every other message on that link behind it. Dropped
    instead, the peer that does not read loses its own copies only. The rule is added
    to those of ``MDSSB_ZENOH_CONFIG``'s ``qos/network``, if any.
    """
    rules = json.loads(config.get_json("qos/network") or "[]") or []
    rules.append({"id": "mdssb_never_block_forwarding", "messages": ["put", "delete"],
                  "flows": ["egress"], "key_exprs": [ALL_KEYS],
                  "overwrite": {"congestion_control": "drop"}})
    config.insert_json5("qos/network", json.dumps(rules))


class Transport:
    """The Zenoh session of one service process.

    Parameters
    ----------
    settings : Settings
        ``zenoh_mode``, ``zenoh_listen``, ``zenoh_connect``, ``zenoh_multicast``,
        ``zenoh_max_message_bytes``, ``zenoh_config``.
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
        #: ``(key, payload, seal or None)`` of every message to send (`publish`, `send`).
        self._outbox: queue.Queue = queue.Queue(OUTBOX_CAPACITY)
        #: Messages `publish` dropped because the queue was full.
        self.dropped = 0
        self._session: zenoh.Session | None = None
        self._subscriber = None
        self._ros: dict[str, zenoh.Subscriber] = {}
        self._ros_lock = threading.Lock()

    def open(self) -> None:
        """Open the session, listening on `endpoints` (raises RuntimeError if it cannot)."""
        s = self.settings
        self.endpoints = resolve_endpoints(s.zenoh_listen)
        connect = [e.strip() for e in s.zenoh_connect.split(",") if e.strip()]
        where = "MDSSB_ZENOH_LISTEN / MDSSB_ZENOH_CONNECT" + (
            " / MDSSB_ZENOH_CONFIG" if s.zenoh_config else "")
        try:
            config = zenoh_config(
                s.zenoh_mode, self.endpoints, connect, s.zenoh_multicast,
                max_message_bytes=s.zenoh_max_message_bytes, base=s.zenoh_config)
            forward_without_blocking(config)
            self._session = zenoh.open(config)
        except ValueError as e:
            raise RuntimeError(str(e)) from None
        except zenoh.ZError as e:
            raise RuntimeError(f"{where}: the Zenoh session could not open ({e})") from None

    def subscribe(self) -> None:
        """Take every session's samples, for `drain` to move to `inbox`."""
        self._subscriber = self._session.declare_subscriber(
            SAMPLES_KEYS, zenoh.handlers.FifoChannel(CHANNEL_CAPACITY))

    def listen_ros(self, keys: set[str]) -> None:
        """Take the messages of exactly these ROS 2 keys from now on (besides every
        session's samples): subscribe to the new ones, drop the others."""
        with self._ros_lock:
            if self._session is None or self._session.is_closed():
                return
            for key in set(self._ros) - keys:
                try:
                    self._ros.pop(key).undeclare()
                except zenoh.ZError:  # the session is closing
                    pass
            for key in keys - set(self._ros):
                try:
                    self._ros[key] = self._session.declare_subscriber(key, self._take_ros)
                except zenoh.ZError:
                    log.warning("could not subscribe to the ROS key %s", key)

    def _take_ros(self, sample) -> None:
        self.inbox.put((str(sample.key_expr), sample.payload.to_bytes(), time.monotonic()))

    def drain(self) -> None:
        """Move messages from the subscriber to `inbox` until the session closes."""
        while True:
            try:
                sample = self._subscriber.recv()
            except zenoh.ZError:  # the session closed
                return
            self.inbox.put((str(sample.key_expr), sample.payload.to_bytes(), time.monotonic()))

    def publish(self, session_id: str, channel: str, payload, seal: Seal | None = None
                ) -> None:
        """Queue ``payload`` as JSON, to be sealed with ``seal`` when given, for a session's
        ``labels`` or ``feedback`` key; nothing for an empty payload. Never waits: when
        the queue is full (nothing is being sent) the payload is dropped and counted."""
        if not payload or self._session is None:
            return
        try:
            self._outbox.put_nowait((session_key(session_id, channel),
                                     json.dumps(payload).encode(), seal))
        except queue.Full:
            self.dropped += 1

    def send(self, stop) -> None:
        """Send what `publish` queued until ``stop`` is set and the queue is empty (the
        *send* thread).

        Messages are sealed here, in the order they are sent: a receiver takes only
        counters above the last one it opened, and two threads publish a session's
        labels (labelling, and its end).

        DROP, not BLOCK: a peer that stops reading fills its own link's queue, and a
        blocking put would hold this thread, and every session's events behind it, for
        as long as Zenoh keeps that link; dropped, the peer loses its own messages only.
        """
        while not (stop.is_set() and self._outbox.empty()):
            try:
                key, data, seal = self._outbox.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                with self.busy.timed("publish_s"):
                    if seal is not None:
                        data = seal.seal(data)
                    self._session.put(key, data, encoding=zenoh.Encoding.APPLICATION_JSON
                                      if seal is None else
                                      zenoh.Encoding.APPLICATION_OCTET_STREAM,
                                      congestion_control=zenoh.CongestionControl.DROP)
            except zenoh.ZError:
                log.warning("could not publish on %s", key)

    def close(self) -> None:
        """Close the session (an open one hangs exit); ends `drain`."""
        if self._session is not None:
            with self._ros_lock:
                self._ros.clear()
                self._session.close()

    @property
    def is_open(self) -> bool:
        return self._session is not None and not self._session.is_closed()
