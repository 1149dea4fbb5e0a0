"""Listener lists: how views follow the headless core (axes, sources, segmenter).

Core objects never know their views; they hold a :class:`Listeners` and call
:meth:`Listeners.notify` with a snapshot. A failing listener is logged once and never
stops the caller: a broken view must not stop the axes, a stream or segmentation.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")

log = logging.getLogger(__name__)


class Listeners(Generic[T]):
    """A thread-safe list of callbacks taking one value.

    Parameters
    ----------
    name : str
        What is observed, for the log message of a failing listener.
    """

    def __init__(self, name: str) -> None:
        self._name = name
        self._lock = threading.Lock()
        self._items: list[Callable[[T], None]] = []
        self._failed: set[int] = set()

    def __bool__(self) -> bool:
        return bool(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def add(self, listener: Callable[[T], None]) -> Callable[[], None]:
        """Subscribe ``listener``; returns a function that unsubscribes it (safe to call twice)."""
        with self._lock:
            self._items.append(listener)

        def remove() -> None:
            with self._lock:
                if listener in self._items:
                    self._items.remove(listener)

        return remove

    def notify(self, value: T) -> None:
        """Call every listener with ``value``, in subscription order."""
        with self._lock:
            items = list(self._items)
        for listener in items:
            try:
                listener(value)
            except Exception:  # a broken view must never stop the caller
                if id(listener) not in self._failed:
                    self._failed.add(id(listener))
                    log.exception("%s listener %r failed (reported once)", self._name, listener)
