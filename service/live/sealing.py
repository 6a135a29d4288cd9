"""Sealed live payloads, ``mdssb.sealed.v1`` (docs/live.md, "Sealed payloads").

With tokens configured, every payload on a session's keys is sealed with a key only
the rig and the service know: derived from the session's token, one per key (so per
session and per direction), by HKDF-SHA256; sealed with ChaCha20-Poly1305. A sealed
message is::

    magic b"MDS\\x01" | counter, 8 bytes big-endian | nonce, 12 bytes | ciphertext + tag

with the magic, the counter and the key expression as associated data. A peer without
the token can neither read a payload nor forge one; the counter, strictly increasing
per key, stops a replay of what it has recorded.

Why this shape:

- The key derives from SHA-256 of the token, which is what the database keeps of it
  (``token_hash``): whichever instance labels the session, after a restart or a
  takeover, has the key without the token ever being stored.
- Every sender of a key may be a different process over a session's life (an instance
  taking over publishes its labels), so nonces are random, never a counter that two
  senders could both start at 0; 96 random bits are safe far beyond a session's
  messages.
- Counters are microseconds of UTC time, or one more than the sender's last if that is
  larger: a sender that takes over continues above its predecessor without knowing its
  last counter, as long as clocks agree to within the takeover time (seconds).
"""

from __future__ import annotations

import os
import struct
import threading
import time

from cryptography.exceptions import InvalidTag
from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

from service.live.wire import KEY_KINDS, session_key

__all__ = ["FORMAT", "MAGIC", "OVERHEAD", "Seal", "SealError", "WrongKey", "derive_key",
           "session_seals"]

FORMAT = "mdssb.sealed.v1"
MAGIC = b"MDS\x01"
_SALT = FORMAT.encode()
_COUNTER = struct.Struct(">Q")
_NONCE_BYTES = 12
_TAG_BYTES = 16
_HEADER_BYTES = len(MAGIC) + _COUNTER.size + _NONCE_BYTES
#: Bytes a seal adds to a payload.
OVERHEAD = _HEADER_BYTES + _TAG_BYTES


class SealError(ValueError):
    """A payload that is not sealed, or not sealed for this key, or replayed."""


class WrongKey(SealError):
    """A sealed payload whose seal does not verify: another token, another key, altered."""


def derive_key(token_digest: bytes, key_expr: str) -> bytes:
    """The 32-byte key of one session key.

    Parameters
    ----------
    token_digest : bytes
        SHA-256 of the session token's UTF-8 bytes (32 bytes).
    key_expr : str
        The session key the payloads travel on, e.g. ``mdssb/sessions/{id}/samples``.
    """
    if len(token_digest) != 32:
        raise ValueError(f"token_digest: expected 32 bytes (SHA-256), got {len(token_digest)}")
    return HKDF(algorithm=hashes.SHA256(), length=32, salt=_SALT,
                info=key_expr.encode()).derive(token_digest)


class Seal:
    """Sealing and opening of the payloads on one session key.

    Parameters
    ----------
    key_expr : str
        The key (`service.live.wire.session_key`).
    token_digest : bytes
        SHA-256 of the session's token.

    Attributes
    ----------
    last_opened : int
        The counter of the last payload opened; only a larger one is accepted.
    """

    def __init__(self, key_expr: str, token_digest: bytes):
        self.key_expr = key_expr
        self._aead = ChaCha20Poly1305(derive_key(token_digest, key_expr))
        self._bound = key_expr.encode()
        self._lock = threading.Lock()  # a session's labels are sent from two threads
        self._last_sealed = 0
        self.last_opened = 0

    def seal(self, plaintext: bytes, *, counter: int | None = None,
             nonce: bytes | None = None) -> bytes:
        """The sealed message of ``plaintext``; ``counter`` and ``nonce`` are chosen
        (time and random) unless given, as for a test vector."""
        with self._lock:
            if counter is None:
                counter = max(self._last_sealed + 1, time.time_ns() // 1000)
            self._last_sealed = max(self._last_sealed, counter)
        nonce = os.urandom(_NONCE_BYTES) if nonce is None else nonce
        if len(nonce) != _NONCE_BYTES:
            raise ValueError(f"nonce: expected {_NONCE_BYTES} bytes, got {len(nonce)}")
        header = MAGIC + _COUNTER.pack(counter)
        return header + nonce + self._aead.encrypt(nonce, plaintext, header + self._bound)

    def open(self, payload: bytes) -> bytes:
        """The plaintext of a sealed message, once its seal and counter are checked.

        Raises
        ------
        SealError
            Not sealed, sealed with another key (or altered), or a counter not above
            the last one opened.
        """
        if payload[:len(MAGIC)] != MAGIC:
            raise SealError(f"not sealed; this session's payloads are {FORMAT} with its "
                            "token (docs/live.md)")
        if len(payload) < OVERHEAD:
            raise SealError(f"{len(payload)} bytes is shorter than a seal ({OVERHEAD})")
        header = payload[:len(MAGIC) + _COUNTER.size]
        (counter,) = _COUNTER.unpack_from(header, len(MAGIC))
        nonce = payload[len(header):_HEADER_BYTES]
        try:
            plaintext = self._aead.decrypt(nonce, payload[_HEADER_BYTES:], header + self._bound)
        except InvalidTag:
            raise WrongKey("the seal does not verify: sealed with another session's "
                           "token or key, or altered") from None
        if counter <= self.last_opened:
            raise SealError(f"counter {counter} is not above the last one opened "
                            f"({self.last_opened}): a replay")
        self.last_opened = counter
        return plaintext


def session_seals(session_id: str, token_digest: bytes) -> dict[str, Seal]:
    """The `Seal` of each of a session's keys (`service.live.wire.KEY_KINDS`)."""
    return {kind: Seal(session_key(session_id, kind), token_digest) for kind in KEY_KINDS}
