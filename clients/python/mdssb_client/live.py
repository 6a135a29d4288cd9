"""A student's live session: stream samples over Zenoh, get labels and feedback back.

Needs the ``live`` extra (``pip install 'mdssb-client[live]'``, which brings
eclipse-zenoh). The protocol is the service's ``docs/live.md``: samples go to
``mdssb/sessions/{id}/samples`` as ``mdssb.sample.v1`` rows, events come back on
``.../labels`` and feedback on ``.../feedback``, both JSON.
"""

from __future__ import annotations

import atexit
import json
import logging
import os
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from typing import Any
from urllib.parse import urlsplit

from . import wire
from .errors import Conflict, ConnectionFailed, MDSSBError, ServerError, WaitTimeout
from .models import SessionCreated, SessionState
from .sealing import FORMAT, SealedKey, SealError

log = logging.getLogger("mdssb_client")

#: Rows per Zenoh message when sending many at once (a message may be up to 4 MiB).
MAX_ROWS_PER_MESSAGE = 500
_STOP = object()


def _zenoh():
    try:
        import zenoh
    except ImportError as exc:
        raise ImportError("StudentSession needs eclipse-zenoh, the 'live' extra: "
                          "pip install 'mdssb-client[live]'") from exc
    return zenoh


#: Largest Zenoh message taken in, as on the service (its ``MDSSB_ZENOH_MAX_MESSAGE_BYTES``
#: default): a 4 MiB payload and room for a seal and framing. Zenoh's own default, 1 GiB,
#: would let any peer on the link make this process buffer that much.
MAX_MESSAGE_BYTES = 4 * 1024 * 1024 + 64 * 1024


def reachable(endpoint: str, base_url: str) -> str:
    """``endpoint`` as a rig can connect to it: a wildcard address (``0.0.0.0``,
    ``[::]``) replaced by the host of ``base_url``, the service's API.

    A service listening on every interface (in a container, say) reports that as its
    endpoint; the host its API is reached at is one the rig reaches. The port is the
    reported one: each labelling process of a service has its own.
    """
    protocol, slash, address = endpoint.partition("/")
    host, colon, port = address.rpartition(":")
    if slash and colon and host in ("0.0.0.0", "[::]", "::"):
        api_host = urlsplit(base_url).hostname
        if api_host:
            return f"{protocol}/{f'[{api_host}]' if ':' in api_host else api_host}:{port}"
    return endpoint


def client_config(zenoh, endpoint: str, base=None):
    """Client mode, connected to one explicit endpoint, no multicast scouting: a rig
    talks to the service it was told about and nothing else on the network.

    ``base`` (a ``zenoh.Config`` or the path of a Zenoh JSON5 file, never changed) holds
    what the service's Zenoh network asks of a rig: ``transport/auth/usrpwd``, TLS in
    ``transport/link/tls``. The mode, the endpoint, multicast (off), the largest message
    (`MAX_MESSAGE_BYTES`) and shared memory (off) are set over it, whatever it says.
    """
    config = zenoh.Config() if base is None else zenoh_config_of(zenoh, base)
    for key, value in {"mode": "client", "connect/endpoints": [endpoint],
                       "scouting/multicast/enabled": False,
                       "transport/link/rx/max_message_size": MAX_MESSAGE_BYTES,
                       "transport/shared_memory/enabled": False}.items():
        config.insert_json5(key, json.dumps(value))
    return config


def zenoh_config_of(zenoh, base):
    """A new ``zenoh.Config``: a copy of ``base``, or read from the JSON5 (or JSON, YAML)
    file it names; ValueError if the file cannot be read."""
    if isinstance(base, zenoh.Config):
        return zenoh.Config.from_json5(str(base))
    try:
        return zenoh.Config.from_file(os.fspath(base))
    except zenoh.ZError as exc:
        raise ValueError(f"zenoh_config: {base} is not a Zenoh configuration ({exc})") from None


_open_links: set[_Link] = set()
_links_lock = threading.Lock()
_exit_hook = False


def _close_open_links() -> None:
    for link in list(_open_links):
        link.close()


def _track(link: _Link) -> None:
    """Close ``link`` at interpreter exit if nobody closed it before.

    Zenoh runs Python callbacks on a non-daemon thread that lives as long as the Zenoh
    session, and the interpreter joins non-daemon threads before it runs `atexit`
    handlers: an open session would hang the exit. ``threading._register_atexit``
    (what `concurrent.futures` uses) runs before that join.
    """
    global _exit_hook
    with _links_lock:
        if not _exit_hook:
            getattr(threading, "_register_atexit", atexit.register)(_close_open_links)
            _exit_hook = True
        _open_links.add(link)


class _Link:
    """One open Zenoh session with the session's publisher and subscribers."""

    def __init__(self, zenoh, endpoint: str, keys: SessionCreated, inbox: queue.SimpleQueue,
                 zenoh_config=None):
        self.session = zenoh.open(client_config(zenoh, endpoint, zenoh_config))
        self.closed = False
        _track(self)
        try:
            def collect(sample) -> None:
                # Zenoh's own thread: only hand the payload over, never call into Zenoh.
                inbox.put((str(sample.key_expr), sample.payload.to_bytes()))

            self.subscribers = [self.session.declare_subscriber(key, collect)
                                for key in (keys.labels_key, keys.feedback_key)]
            # BLOCK: a sample waits for room on the link rather than being dropped.
            self.publisher = self.session.declare_publisher(
                keys.samples_key, congestion_control=zenoh.CongestionControl.BLOCK)
        except BaseException:
            self.close()
            raise

    def matched(self) -> bool:
        return bool(self.publisher.matching_status.matching)

    def put(self, payload: bytes, seal: Callable[[bytes], bytes] | None = None) -> None:
        step = MAX_ROWS_PER_MESSAGE * wire.ROW_BYTES
        for lo in range(0, len(payload), step):
            chunk = payload[lo:lo + step]
            self.publisher.put(chunk if seal is None else seal(chunk))

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        with _links_lock:
            _open_links.discard(self)
        for thing in (*getattr(self, "subscribers", ()), getattr(self, "publisher", None)):
            if thing is not None:
                try:
                    thing.undeclare()
                except Exception:  # the session may be gone already
                    pass
        try:
            self.session.close()
        except Exception:
            log.debug("closing the Zenoh session failed", exc_info=True)


class StudentSession:
    """A live student session, from start to end.

    Parameters
    ----------
    client : Client
        A blocking `mdssb_client.Client` for the REST calls.
    library_id : str
        The expert library the session is labelled with.
    tooth : int
        FDI code of the tooth being extracted.
    student : str, optional
        The student's name. With a student token, leave it out: the session is the
        token's own student's (another name is refused); a teacher's token names one.
    endpoint : str, optional
        Zenoh endpoint to connect to, e.g. ``tcp/127.0.0.1:7447``; default the first of
        the ``endpoints`` the service answers when the session starts.
    zenoh_config : str, os.PathLike or zenoh.Config, optional
        What the service's Zenoh network asks of a rig (user and password, TLS
        certificates): a Zenoh JSON5 file's path, or a ``zenoh.Config``, read here (a
        file that cannot be read is a ValueError now). Client mode, the endpoint, no
        multicast scouting, the largest message and no shared memory are set over it
        (`client_config`). See the service's docs/operations.md, "Securing the live path".
    on_event : callable, optional
        Called with each event dict (label events, and feedback with ``"type":
        "feedback"``) on a thread of this object's own, never on Zenoh's.
    **extra
        More fields of ``POST /v1/sessions``: ``tooth_frame``, ``lookahead_s``.

    Examples
    --------
    >>> with StudentSession(client, library_id=lib, tooth=11,           # doctest: +SKIP
    ...                     student="student-17") as live:
    ...     for rows in rig:
    ...         live.send(*rows)
    ...     print(live.feedback["summary"])
    ...     final = live.end()
    """

    def __init__(self, client, *, library_id: str, tooth: int, student: str | None = None,
                 endpoint: str | None = None, zenoh_config=None,
                 on_event: Callable[[dict], Any] | None = None, **extra):
        self._zenoh = _zenoh()
        self._zenoh_config = (None if zenoh_config is None
                              else zenoh_config_of(self._zenoh, zenoh_config))
        self.client = client
        self.library_id, self.tooth, self.student = library_id, tooth, student
        self.endpoint = endpoint
        self._endpoint_given = endpoint is not None
        self.on_event = on_event
        self._extra = extra
        self.created: SessionCreated | None = None
        #: Every label event received, in order of arrival.
        self.received: list[dict] = []
        #: Messages refused because they were not sealed with this session's token (a
        #: sealed session only): forged, altered or replayed.
        self.refused = 0
        self._seals: dict[str, SealedKey] | None = None
        self._feedback: dict | None = None
        self._sent = bytearray()  # every row sent, to resend what the service lost
        self._next_seq = 0
        self._resent = 0  # rows sent again by resume: the service counts them twice
        self._lock = threading.RLock()  # sending and reconnecting
        self._link: _Link | None = None
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._queue: deque = deque(maxlen=100_000)  # bounded: nobody may be reading
        self._cond = threading.Condition()
        self._ended_seen = False
        self._closed = False
        self._ended = False
        self._dispatcher: threading.Thread | None = None

    # -- properties ----------------------------------------------------------------------

    @property
    def id(self) -> str | None:
        """The session id, once started."""
        return self.created.id if self.created else None

    @property
    def token(self) -> str | None:
        """The token good for this session alone."""
        return self.created.token if self.created else None

    @property
    def feedback(self) -> dict | None:
        """The latest feedback: shares of time per primitive, the experts', sentences."""
        return self._feedback

    @property
    def sent(self) -> int:
        """How many samples have been sent (the next ``seq``)."""
        return self._next_seq

    # -- lifecycle -----------------------------------------------------------------------

    def __enter__(self) -> StudentSession:
        if self.created is None:
            self.start()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            # A block that finished normally ends its session; after an error the
            # session is left active for the service's records.
            if exc_type is None and self.created is not None and not self._ended:
                self.end()
        finally:
            self.close()

    def start(self, timeout: float = 10.0) -> SessionCreated:
        """Start the session over REST and connect to its Zenoh keys (once: calling it
        again, or entering a ``with`` block, returns the same session).

        Returns once the service's subscriber matches this publisher, so the first
        samples are not sent into the void.

        Raises
        ------
        ConnectionFailed
            Zenoh could not connect to the endpoint.
        WaitTimeout
            The service's subscriber did not match within ``timeout`` seconds.
        """
        if self.created is not None:
            # One object, one session: entering a with block starts it. A start whose
            # connection failed is retried here, resending what was kept meanwhile.
            if self._link is None and not (self._ended or self._closed):
                self.resume(timeout)
            return self.created
        self.created = self.client.start_session(self.library_id, self.tooth, self.student,
                                                 **self._extra)
        self._seals = self._seals_of(self.created)
        if self.endpoint is None:
            if not self.created.endpoints:
                raise MDSSBError("the service named no Zenoh endpoint; pass endpoint=")
            self.endpoint = reachable(self.created.endpoints[0], self.client.base_url)
        self._dispatcher = threading.Thread(target=self._dispatch, daemon=True,
                                            name=f"mdssb-session-{self.created.id[:8]}")
        self._dispatcher.start()
        with self._lock:
            self._connect(time.monotonic() + timeout)
        return self.created

    @staticmethod
    def _seals_of(created: SessionCreated) -> dict[str, SealedKey] | None:
        if created.sealing is None:
            return None
        if created.sealing != FORMAT:
            raise MDSSBError(f"the service seals payloads as {created.sealing!r}; this "
                             f"client knows {FORMAT} only")
        return {key.rpartition("/")[2]: SealedKey(key, created.token)
                for key in (created.samples_key, created.labels_key, created.feedback_key)}

    def _seal(self) -> Callable[[bytes], bytes] | None:
        return self._seals["samples"].seal if self._seals else None

    def _connect(self, deadline: float) -> None:
        zenoh = self._zenoh
        while True:
            try:
                link = _Link(zenoh, self.endpoint, self.created, self._inbox,
                             self._zenoh_config)
                break
            except zenoh.ZError as exc:
                if time.monotonic() >= deadline:
                    raise ConnectionFailed(f"Zenoh could not connect to {self.endpoint}: "
                                           f"{exc}") from None
                time.sleep(0.2)
        self._link = link
        while not link.matched():
            if time.monotonic() >= deadline:
                self._disconnect()
                raise WaitTimeout(f"the service's subscriber on {self.created.samples_key} "
                                  f"did not appear at {self.endpoint}")
            time.sleep(0.01)

    def _disconnect(self) -> None:
        if self._link is not None:
            self._link.close()
        self._link = None

    def send(self, t, position, quaternion, force, torque) -> range:
        """Send one sample (``t`` a number) or several (``t`` a sequence, the others one
        row per sample); sequence numbers are assigned from 0.

        Every row is kept in memory, so that `resume` can resend what the service did not
        store.

        Returns
        -------
        range
            The sequence numbers given to the rows.
        """
        with self._lock:
            if self.created is None:
                raise RuntimeError("start the session before sending")
            if self._ended or self._closed:
                raise RuntimeError("the session has ended" if self._ended
                                   else "the session has been closed")
            first = self._next_seq
            payload = wire.encode(first, t, position, quaternion, force, torque)
            n = len(payload) // wire.ROW_BYTES
            self._sent += payload
            self._next_seq += n
            if self._link is not None:
                self._link.put(payload, self._seal())
        return range(first, first + n)

    def resume(self, timeout: float = 60.0) -> int:
        """Reconnect after a disconnect or a restart of the service, and resend every
        sample it has not stored.

        Waits for the service to be ready, asks it where the session is labelled now (the
        ``endpoints`` of its state: after the instance that labelled it is gone, the
        instance that took it over), opens a new Zenoh session there, reads ``last_seq``
        over REST and resends the rows from its ``resume_from`` (``last_seq + 1``, or the
        first row a restart's downtime kept from it; rows it has received but not stored
        or taken in order yet come twice, and are dropped there as duplicates).

        Returns
        -------
        int
            The number of rows resent.
        """
        if self.created is None:
            raise RuntimeError("start the session before resuming it")
        deadline = time.monotonic() + timeout
        with self._lock:
            if self._closed:
                raise RuntimeError("the session has been closed")
            self._disconnect()
            self.client.wait_until_ready(timeout=max(deadline - time.monotonic(), 0.1))
            if not self._endpoint_given:
                # A restarted service may listen elsewhere (a port chosen at start-up), and
                # another instance may have taken the session over.
                self.endpoint = self._current_endpoint(deadline)
            self._connect(deadline)
            # Read after connecting: rows that reach the service from now on are not lost.
            state = self.client.session(self.created.id)
            first = (state.resume_from if state.resume_from is not None
                     else 0 if state.last_seq is None else state.last_seq + 1)
            missing = bytes(self._sent[first * wire.ROW_BYTES:])
            self._link.put(missing, self._seal())
            self._resent += len(missing) // wire.ROW_BYTES
        return len(missing) // wire.ROW_BYTES

    def _current_endpoint(self, deadline: float) -> str:
        while True:
            try:
                state = self.client.session(self.created.id)
                break
            except ServerError as exc:
                # 503: the instance that labelled the session does not answer, and its
                # lease has not run out yet for another one to take the session over.
                if exc.status != 503 or time.monotonic() >= deadline:
                    raise
                time.sleep(0.5)
        if "endpoints" in state.model_fields_set:
            endpoints = state.endpoints
        else:  # a state without endpoints: the answering service labels every session
            endpoints = self.client.live().endpoints
        return reachable(endpoints[0], self.client.base_url) if endpoints else self.endpoint

    def state(self) -> SessionState:
        """The session's state over REST (counts, ``last_seq``, labels, feedback)."""
        return self.client.session(self.created.id)

    def end(self, timeout: float = 10.0) -> SessionState:
        """End the session over REST and return its final state.

        First waits (up to ``timeout`` seconds) until the service has taken every row
        sent: rows still in flight when the session ends would be refused. Then ends
        it, waits up to ``timeout`` seconds for the ``ended`` event, so that `events`
        ends with it, and closes the Zenoh session.
        """
        if self.created is None:
            raise RuntimeError("the session was never started")
        with self._lock:  # no rows may join while it ends
            self._settle(time.monotonic() + timeout)
            try:
                state = self.client.end_session(self.created.id)
            except Conflict:
                # Already ended, e.g. by a retry whose first attempt went through.
                state = self.client.session(self.created.id)
                if state.state != "ended":
                    raise
            self._ended = True
        # From an on_event callback (the dispatcher thread) nobody else could deliver
        # the ``ended`` event, so there is nothing to wait for.
        if threading.current_thread() is not self._dispatcher:
            with self._cond:
                self._cond.wait_for(lambda: self._ended_seen, timeout)
        self.close()
        return state

    def _settle(self, deadline: float) -> None:
        if self._next_seq == 0:
            return
        while True:
            state = self.client.session(self.created.id)
            # One publisher's messages arrive in order: the last row there means all
            # are. Counting what was received covers a last row that was refused.
            if state.state != "active" or (state.last_seq is not None
                                            and state.last_seq >= self._next_seq - 1):
                return
            if state.counts.received >= self._next_seq + self._resent:
                return
            if time.monotonic() >= deadline:
                log.warning("session %s: the service has not received every row sent; "
                            "ending it anyway", self.created.id)
                return
            time.sleep(0.05)

    def close(self) -> None:
        """Close the Zenoh session (the session on the service stays as it is)."""
        with self._lock:
            self._disconnect()
            if not self._closed:
                self._closed = True
                self._inbox.put(_STOP)
        with self._cond:
            self._cond.notify_all()

    # -- events --------------------------------------------------------------------------

    def events(self, timeout: float | None = None) -> Iterator[dict]:
        """The events as they arrive: label events (``segment``, ``primitive``, ``gap``,
        ``duplicate``, ``rejected``, ``ended``) and ``feedback``.

        Ends after the ``ended`` event, when the session is closed, or when no event
        came for ``timeout`` seconds. Each event is delivered to one iterator only.
        """
        while True:
            with self._cond:
                ready = self._cond.wait_for(
                    lambda: self._queue or self._closed or self._ended_seen, timeout)
                if not ready or not self._queue:
                    return
                event = self._queue.popleft()
            yield event
            if event.get("type") == "ended":
                return

    def _dispatch(self) -> None:
        while True:
            item = self._inbox.get()
            if item is _STOP:
                return
            key, payload = item
            kind = key.rpartition("/")[2]
            if self._seals is not None:
                try:
                    payload = self._seals[kind].open(payload)
                except (KeyError, SealError) as exc:
                    self.refused += 1
                    log.warning("refused a message on %s: %s", key, exc)
                    continue
            try:
                value = json.loads(payload)
            except ValueError:
                log.warning("unreadable message on %s", key)
                continue
            feedback = kind == "feedback"
            for event in value if isinstance(value, list) else [value]:
                if not isinstance(event, dict):
                    continue
                if feedback:
                    event.setdefault("type", "feedback")
                    self._feedback = event
                else:
                    self.received.append(event)
                with self._cond:
                    self._queue.append(event)
                    if event.get("type") == "ended":
                        self._ended_seen = True
                    self._cond.notify_all()
                if self.on_event is not None:
                    try:
                        self.on_event(event)
                    except Exception:
                        log.exception("on_event raised on %r", event.get("type"))

    def __repr__(self) -> str:
        return (f"StudentSession(id={self.id!r}, tooth={self.tooth}, "
                f"student={self.student!r}, sent={self.sent})")
