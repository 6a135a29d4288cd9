"""A live session's event log: every event it reported, in order, as JSON text.

The log is what the session's event stream replays (``GET /v1/sessions/{id}/events``)
and what its end stores. It holds text, not the events' dicts, because a session reports
a segment event a second, and each is a dict holding a dict of three lists: five objects
that Python's cyclic garbage collector walks at every full collection. A class of long
sessions would hold millions of them, and every full collection would hold up the
labelling of every session of the process while it walks them (tens of milliseconds
after a minute of 250 sessions, seconds after half an hour of them). Strings are not
walked, and the text takes about a quarter of the memory.
"""

from __future__ import annotations

import json

from service.finite import finite


def encode(event: dict) -> str:
    """An event as JSON text, as the event stream sends it."""
    try:
        return json.dumps(event, allow_nan=False)
    except ValueError:  # a NaN or infinity, as JSON has none (rare: looked for only then)
        return json.dumps(finite(event))


class EventLog:
    """The events of one session in the order they were reported.

    Not locked: its session's lock guards it, as the rest of `SessionCore`.
    """

    def __init__(self):
        self._text: list[str] = []
        self._types: list[str] = []

    def __len__(self) -> int:
        return len(self._text)

    def extend(self, events: list[dict]) -> None:
        """Add events (dicts with a ``type``) at the end."""
        for event in events:
            self._text.append(encode(event))
            self._types.append(event["type"])

    def since(self, start: int) -> list[tuple[str, str]]:
        """``(type, JSON text)`` of every event from index ``start`` on."""
        return list(zip(self._types[start:], self._text[start:], strict=True))

    def to_list(self) -> list[dict]:
        """Every event as a dict (for storing the log)."""
        return json.loads("[" + ",".join(self._text) + "]")

    def keep(self, types: tuple[str, ...]) -> None:
        """Keep only the events of these types."""
        kept = [(kind, text) for kind, text in zip(self._types, self._text, strict=True)
                if kind in types]
        self._types = [kind for kind, _ in kept]
        self._text = [text for _, text in kept]
