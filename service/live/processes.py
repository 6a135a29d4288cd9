"""Labelling processes: the live sessions of an instance spread over its cores
(docs/live.md, "Labelling processes").

A Python process labels on one core at most (its work thread holds the interpreter
lock), so `mdssb serve` with ``MDSSB_LIVE_PROCESSES`` of N starts N - 1 more processes
beside itself, the *labelling processes*, and `LabellingProcesses` keeps them running.
The rules:

- A labelling process is an instance of its own (`service.live.ownership`): its row in
  ``instances``, its Zenoh router on the instance's listen ports plus k (process k of
  N - 1), its HTTP API on a free port of the same host, which only other instances call.
  It runs no job pool: jobs are the instance's.
- The instance answers every request. A start is placed on the process that labels the
  fewest active sessions (`service.api.placement`) and answered by it; the rig then
  streams to that process's router directly, so no sample crosses a process boundary
  inside the service. Requests for its sessions are forwarded to it, as to any instance.
- A process that dies is replaced: its row is deleted at once, so that its sessions are
  taken over by the first instance their rig asks (from the stored samples, as after a
  restart), and it is started again, with a pause that grows while it keeps dying.
- A labelling process ends with its instance: it reads a pipe from it and stops cleanly
  (storing what it holds) when the pipe closes, however the instance ended.
"""

from __future__ import annotations

import logging
import os
import signal
import stat
import subprocess
import sys
import threading
import time
import uuid
from collections import Counter, deque
from dataclasses import dataclass
from urllib.parse import urlsplit

import httpx

from service.live.transport import free_port
from service.store import queries
from service.store.engine import transaction

log = logging.getLogger("mdssb.instances")

#: How often the processes are looked at.
WATCH_S = 0.5
#: A process that ran this long before it died is started again at once; one that died
#: sooner waits twice as long as the last time, up to `MAX_PAUSE_S`.
STEADY_S = 30.0
MAX_PAUSE_S = 30.0
#: How long the processes have to stop cleanly at shutdown before they are killed
#: (the instance stops its own live bridge meanwhile).
STOP_S = 15.0
#: How long a start placed on a process counts for it: until its session is committed
#: (and counted in the database), about.
PLACED_S = 1.0


def shifted_endpoints(endpoints: str, by: int) -> str:
    """``endpoints`` (comma-separated Zenoh endpoints) with each port moved up by ``by``;
    a port of 0 stays 0 (a free port)."""
    out = []
    for endpoint in filter(None, (e.strip() for e in endpoints.split(","))):
        locator, sep, extra = endpoint.partition("#")  # Zenoh's #iface=... metadata
        head, _, port = locator.rpartition(":")
        if port.isdigit() and int(port):
            locator = f"{head}:{int(port) + by}"
        out.append(locator + sep + extra)
    return ",".join(out)


def process_environment(settings, k: int, name: str, port: int) -> dict[str, str]:
    """The environment of labelling process ``k``: the instance's settings, with its own
    name, HTTP port, advertise URL and Zenoh listen ports, no job pool, no processes."""
    env = {key: value for key, value in os.environ.items() if not key.startswith("MDSSB_")}
    for setting, value in settings.model_dump().items():
        if value is not None:
            env[f"MDSSB_{setting.upper()}"] = str(value)
    own = {"port": port, "zenoh_listen": shifted_endpoints(settings.zenoh_listen, k),
           "workers": 0, "live_processes": 1, "instance_name": name,
           # Every process writes the same database: its migrations have run.
           "database_url": settings.url}
    if settings.advertise_url:
        # The instance's host; its scheme and path may be a proxy's, the process's are not.
        host = urlsplit(settings.advertise_url).hostname
        own["advertise_url"] = f"http://{f'[{host}]' if ':' in host else host}:{port}"
    env.update({f"MDSSB_{setting.upper()}": str(value) for setting, value in own.items()})
    return env


@dataclass
class _Slot:
    """Labelling process ``k``: the one running now and how it has fared."""

    k: int
    process: subprocess.Popen | None = None
    name: str = ""
    url: str = ""
    started: float = 0.0
    ready: bool = False
    pause_s: float = 0.0
    next_start: float = 0.0
    restarts: int = 0


class LabellingProcesses:
    """Start the labelling processes of an instance, replace the ones that die, and stop
    them with it.

    Parameters
    ----------
    settings : Settings
        The instance's; `Settings.labelling_processes` counts the instance itself.
    sessions : sessionmaker
        The database, where a dead process's row is deleted.
    parent : str
        The instance's name; each process is named after it.
    """

    def __init__(self, settings, sessions, parent: str):
        self.settings, self.db, self.parent = settings, sessions, parent
        self._slots = [_Slot(k) for k in range(1, settings.labelling_processes)]
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._placed: deque[tuple[float, str]] = deque()

    @property
    def names(self) -> list[str]:
        """The instance names of the processes that run and answer now."""
        with self._lock:
            return [s.name for s in self._slots if s.process is not None and s.ready]

    @property
    def running(self) -> list[str]:
        """The instance names of the processes that run now, answering or not yet."""
        with self._lock:
            return [s.name for s in self._slots
                    if s.process is not None and s.process.poll() is None]

    def rank(self, active: dict[str, int], names: list[str]) -> list[str]:
        """``names`` (the instance first), those with the fewest sessions first: their
        ``active`` sessions and the starts placed on them in the last `PLACED_S`
        seconds; the first is counted as placed. One ranking at a time, so that starts
        at the same moment are spread."""
        with self._lock:
            now = time.monotonic()
            while self._placed and self._placed[0][0] < now - PLACED_S:
                self._placed.popleft()
            recent = Counter(name for _, name in self._placed)
            order = sorted(names, key=lambda name: active.get(name, 0) + recent[name])
            self._placed.append((now, order[0]))
            return order

    def placed(self, name: str) -> None:
        """Count a start placed on ``name`` after the first of its `rank` refused it."""
        with self._lock:
            self._placed.append((time.monotonic(), name))

    def state(self) -> list[dict]:
        """Each process: its name, pid, where this host reaches its HTTP API, whether it
        runs and answers, how often it was started again."""
        with self._lock:
            return [{"instance": s.name, "pid": s.process.pid if s.process else None,
                     "url": s.url, "running": s.process is not None
                     and s.process.poll() is None, "ready": s.ready,
                     "restarts": s.restarts} for s in self._slots]

    def start(self) -> None:
        for slot in self._slots:
            self._spawn(slot)
        self._thread = threading.Thread(target=self._watch, name="mdssb-labellers",
                                        daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Ask every process to stop cleanly; kill the ones still running after
        `STOP_S`."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        with self._lock:
            running = [s.process for s in self._slots if s.process is not None]
        for process in running:
            _close(process)
        deadline = time.monotonic() + STOP_S
        for process in running:
            try:
                process.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("labelling process %s did not stop in %g s; killed",
                            process.pid, STOP_S)
                process.kill()
                process.wait()

    def _spawn(self, slot: _Slot) -> None:
        name = f"{self.parent}/{slot.k}-{uuid.uuid4().hex[:6]}"
        port = free_port(self.settings.host.strip("[]") or "0.0.0.0")
        env = process_environment(self.settings, slot.k, name, port)
        # A session of its own: a terminal's Ctrl-C or a group's signal reaches the
        # instance, which stops its processes itself (a process ended behind its back
        # would be started again).
        process = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "serve", "--log-level", "warning"],
            env=env, stdin=subprocess.PIPE, start_new_session=True)
        with self._lock:
            slot.process, slot.name, slot.started = process, name, time.monotonic()
            slot.url, slot.ready = _local_url(self.settings.host, port), False
        log.info("labelling process %d started: %s, pid %d, HTTP port %d", slot.k, name,
                 process.pid, port)

    def _watch(self) -> None:
        while not self._stop.wait(WATCH_S):
            for slot in self._slots:
                try:
                    self._look_at(slot)
                except Exception:  # one failed look must not end the watch of them all
                    log.exception("labelling process %d could not be looked after", slot.k)

    def _look_at(self, slot: _Slot) -> None:
        now = time.monotonic()
        if slot.process is None:
            if now >= slot.next_start and not self._stop.is_set():
                slot.restarts += 1
                slot.pause_s = min(MAX_PAUSE_S, max(1.0, 2 * slot.pause_s))
                slot.next_start = now + slot.pause_s  # should the start itself fail
                self._spawn(slot)
            return
        code = slot.process.poll()
        if code is None and not slot.ready:
            slot.ready = _answers(slot.url)
        if code is None or self._stop.is_set():
            return
        ran = now - slot.started
        if ran >= STEADY_S:
            slot.pause_s = 0.0
        wait = 0.0 if ran >= STEADY_S else min(MAX_PAUSE_S, max(1.0, 2 * slot.pause_s))
        log.warning("labelling process %d (%s) ended with code %s after %.0f s; its "
                    "sessions go to the instances their rigs ask next; starting it again "
                    "in %g s", slot.k, slot.name, code, ran, wait)
        with self._lock:
            slot.process, slot.ready, slot.next_start = None, False, now + wait
        # Gone now, not once its lease has run out: its rigs resume at once. Should the
        # database be away, the lease ends it instead.
        try:
            with transaction(self.db) as db:
                queries.delete_instance(db, slot.name)
        except Exception:
            log.exception("could not delete the row of labelling process %s", slot.name)


def _local_url(host: str, port: int) -> str:
    """Where this host reaches a process listening on ``host``:``port``."""
    host = {"0.0.0.0": "127.0.0.1", "": "127.0.0.1", "::": "::1"}.get(host, host)
    return f"http://{f'[{host}]' if ':' in host else host}:{port}"


def _answers(url: str) -> bool:
    """Whether the process at ``url`` is ready (``/readyz``): it takes requests."""
    try:
        return httpx.get(f"{url}/readyz", timeout=1.0).status_code == 200
    except httpx.HTTPError:
        return False


def _close(process: subprocess.Popen) -> None:
    """End ``process`` cleanly: its pipe closed and SIGTERM (either one stops it)."""
    try:
        process.stdin.close()
    except OSError:
        pass
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)


def end_with_parent() -> None:
    """Stop this process cleanly (SIGTERM to itself) once the pipe from the instance that
    started it closes: it ended, cleanly or not."""
    try:
        piped = stat.S_ISFIFO(os.fstat(sys.stdin.fileno()).st_mode)
    except (OSError, ValueError):
        piped = False
    if not piped:  # not started by an instance: nothing to watch
        log.warning("MDSSB_INSTANCE_NAME is set but no instance started this process")
        return

    def wait() -> None:
        try:
            while sys.stdin.buffer.read(4096):
                pass
        except (OSError, ValueError):
            pass
        # Its instance stopped (it closes the pipe first) or was killed: either way.
        log.info("the instance that started this labelling process has ended; stopping")
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=wait, name="mdssb-parent", daemon=True).start()
