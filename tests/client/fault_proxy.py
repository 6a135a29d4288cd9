"""An HTTP/1.1 proxy in front of the real service that injects faults on request.

Each request that comes in takes the next fault of the list (then none):

- ``"drop"``: forward it to the service, read the service's answer, and close the
  connection without passing the answer on (the request had its effect, the client
  saw a broken connection);
- ``"429"`` / ``"503"``: answer that status with a problem+json body (and
  ``Retry-After`` for 429) without forwarding.
"""

from __future__ import annotations

import json
import socket
import threading

from service.live.transport import free_port


def _read_message(sock: socket.socket, buffer: bytearray) -> bytes | None:
    """One HTTP message (head and Content-Length body) from ``sock``; None at EOF."""
    while b"\r\n\r\n" not in buffer:
        chunk = sock.recv(65536)
        if not chunk:
            return None
        buffer += chunk
    head_end = buffer.index(b"\r\n\r\n") + 4
    length = 0
    for line in bytes(buffer[:head_end]).split(b"\r\n")[1:]:
        name, _, value = line.partition(b":")
        if name.strip().lower() == b"content-length":
            length = int(value.strip())
    while len(buffer) < head_end + length:
        chunk = sock.recv(65536)
        if not chunk:
            return None
        buffer += chunk
    message = bytes(buffer[:head_end + length])
    del buffer[:head_end + length]
    return message


def _canned(status: int, reason: str, headers: dict) -> bytes:
    body = json.dumps({"type": "about:blank", "title": reason, "status": status,
                       "detail": f"injected {status}", "errors": []}).encode()
    lines = [f"HTTP/1.1 {status} {reason}", "content-type: application/problem+json",
             f"content-length: {len(body)}", *(f"{k}: {v}" for k, v in headers.items())]
    return ("\r\n".join(lines) + "\r\n\r\n").encode() + body


class FaultProxy:
    """Listens on a free loopback port and forwards to ``127.0.0.1:target_port``."""

    def __init__(self, target_port: int, faults: list[str | None]):
        self.target_port, self.faults = target_port, list(faults)
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        #: (request line, Idempotency-Key or None, fault) per request seen.
        self.seen: list[tuple[str, str | None, str | None]] = []
        self._lock = threading.Lock()
        self._server = socket.create_server(("127.0.0.1", self.port))
        self._server.settimeout(0.2)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def __enter__(self) -> FaultProxy:
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._server.close()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._server.accept()
            except TimeoutError:
                continue
            threading.Thread(target=self._handle, args=(conn,), daemon=True).start()

    def _handle(self, conn: socket.socket) -> None:
        buffer = bytearray()
        upstream_buffer = bytearray()
        with conn, socket.create_connection(("127.0.0.1", self.target_port)) as upstream:
            while True:
                request = _read_message(conn, buffer)
                if request is None:
                    return
                head = request.split(b"\r\n\r\n", 1)[0].decode("latin-1").split("\r\n")
                key = next((line.split(":", 1)[1].strip() for line in head[1:]
                            if line.lower().startswith("idempotency-key:")), None)
                with self._lock:
                    fault = self.faults.pop(0) if self.faults else None
                    self.seen.append((head[0], key, fault))
                if fault == "429":
                    conn.sendall(_canned(429, "Too Many Requests", {"retry-after": "1"}))
                    continue
                if fault == "503":
                    conn.sendall(_canned(503, "Service Unavailable", {}))
                    continue
                upstream.sendall(request)
                answer = _read_message(upstream, upstream_buffer)
                if fault == "drop" or answer is None:
                    return
                conn.sendall(answer)
