"""``mdssb.sealed.v1``: the live payloads of a service with tokens, sealed with the
session's token (the service's docs/live.md, "Sealed payloads", with test vectors).

Per key of a session, ``key = HKDF-SHA256(ikm=SHA-256(token), salt="mdssb.sealed.v1",
info=key expression)``; a message is ``b"MDS\\x01" | counter (8 bytes, big-endian) |
nonce (12) | ChaCha20-Poly1305(plaintext, associated data = the first 12 bytes and the
key expression)``. A receiver takes only counters above the last one it opened.
Needs the ``live`` extra (``cryptography``).
"""

from __future__ import annotations

import hashlib
import os
import threading
import time

FORMAT = "mdssb.sealed.v1"
MAGIC = b"MDS\x01"
_HEAD = len(MAGIC) + 8  # magic and counter: bound into the seal
_START = _HEAD + 12  # where the ciphertext starts, after the nonce


class SealError(ValueError):
    """A payload that is not sealed for this key, or a replay."""


class SealedKey:
    """Sealing what is sent on one session key and opening what comes on it.

    Parameters
    ----------
    key_expr : str
        The session's key, e.g. ``mdssb/sessions/{id}/samples``.
    token : str
        The session's token (`SessionCreated.token`).
    """

    def __init__(self, key_expr: str, token: str):
        from cryptography.hazmat.primitives import hashes
        from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305
        from cryptography.hazmat.primitives.kdf.hkdf import HKDF

        digest = hashlib.sha256(token.encode()).digest()
        key = HKDF(algorithm=hashes.SHA256(), length=32, salt=FORMAT.encode(),
                   info=key_expr.encode()).derive(digest)
        self.key_expr = key_expr
        self._cipher = ChaCha20Poly1305(key)
        self._lock = threading.Lock()
        self._counter = 0
        #: The counter of the last message opened.
        self.opened = 0

    def seal(self, plaintext: bytes) -> bytes:
        """``plaintext`` sealed, with a counter above every one sent on this key before."""
        with self._lock:
            self._counter = max(self._counter + 1, time.time_ns() // 1000)
            head = MAGIC + self._counter.to_bytes(8, "big")
        nonce = os.urandom(12)
        return head + nonce + self._cipher.encrypt(nonce, plaintext,
                                                   head + self.key_expr.encode())

    def open(self, message: bytes) -> bytes:
        """The plaintext of a sealed message (raises `SealError` if it is not one, was
        sealed with another key, or replays one opened before)."""
        from cryptography.exceptions import InvalidTag

        if not message.startswith(MAGIC) or len(message) < _START + 16:
            raise SealError("not a sealed message")
        counter = int.from_bytes(message[len(MAGIC):_HEAD], "big")
        try:
            plaintext = self._cipher.decrypt(message[_HEAD:_START], message[_START:],
                                             message[:_HEAD] + self.key_expr.encode())
        except InvalidTag:
            raise SealError("the seal does not verify") from None
        if counter <= self.opened:
            raise SealError(f"counter {counter} replays one opened before")
        self.opened = counter
        return plaintext
