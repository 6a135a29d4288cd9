"""The fitted models of stored libraries, parsed once per process and kept, bounded.

A library row is immutable and its id random, so what is derived from it never goes
stale; the models are only read (labelling, spans, figures), never refitted. Parsing a
large library's model takes a while, and every live session and figure of it needs it.
"""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

from mdssb import MDSSB

V = TypeVar("V")

#: Libraries whose models are kept; the least recently used one goes first.
CAPACITY = 16


class BoundedCache(Generic[V]):
    """A thread-safe, least-recently-used cache of at most ``capacity`` values."""

    def __init__(self, capacity: int):
        self.capacity = capacity
        self._items: OrderedDict[Hashable, V] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: Hashable, make: Callable[[], V]) -> V:
        """The value kept for ``key``, else ``make()``'s, then kept."""
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        # Outside the lock: making a value may take a while; others are served meanwhile.
        value = make()
        with self._lock:
            self._items[key] = value
            while len(self._items) > self.capacity:
                self._items.popitem(last=False)
        return value

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)


class LibraryModels(BoundedCache[MDSSB]):
    """Parsed library models by library id."""

    @staticmethod
    def parse(model_text: str) -> MDSSB:
        """The fitted model a library stores (``Library.model``), parsed."""
        return MDSSB.from_dict(json.loads(model_text))

    def model(self, library_id: str, model_text: Callable[[], str]) -> MDSSB:
        """The model of library ``library_id``; ``model_text()`` gives the stored model
        (``Library.model``) when it is not kept, and may raise `LookupError`."""
        return self.get(library_id, lambda: self.parse(model_text()))


#: The process's models, shared by the REST routes and the live bridge.
library_models = LibraryModels(CAPACITY)
