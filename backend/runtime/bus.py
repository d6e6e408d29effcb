"""Fan-out of device samples to their consumers, in the thread that polled them.

Consumers (calibration collector, live gaze cursor, recorder) subscribe and
unsubscribe at any time; a consumer that raises is logged and dropped from that
sample only, so one faulty consumer cannot starve the others.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from typing import Generic, TypeVar

log = logging.getLogger(__name__)

T = TypeVar("T")


class Topic(Generic[T]):
    def __init__(self, name: str) -> None:
        self.name = name
        self._lock = threading.Lock()
        self._subscribers: tuple[Callable[[T], object], ...] = ()
        self.count = 0
        self.last: T | None = None

    def subscribe(self, fn: Callable[[T], object]) -> None:
        with self._lock:
            self._subscribers = (*self._subscribers, fn)

    def unsubscribe(self, fn: Callable[[T], object]) -> None:
        with self._lock:
            self._subscribers = tuple(s for s in self._subscribers if s != fn)

    def publish(self, items: Sequence[T]) -> None:
        subscribers = self._subscribers  # copy-on-write: no lock on the hot path
        for item in items:
            for fn in subscribers:
                try:
                    fn(item)
                except Exception:
                    log.exception("consumer %r of %s failed", fn, self.name)
        if items:
            self.count += len(items)
            self.last = items[-1]
