"""The one clock every sample is stamped on.

Live: ``MonotonicClock`` (``time.monotonic``). Simulation: ``SimClock``, advanced by
the simulated world, so tests and benchmarks run faster than real time while all
code reads time through the same ``Clock`` interface.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on this clock (monotonic, arbitrary origin)."""
        ...


class MonotonicClock:
    def now(self) -> float:
        return time.monotonic()


class SimClock:
    """Simulated time; only its owner (the simulated world) advances it."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._t = start_s
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._t

    def advance_to(self, t_s: float) -> None:
        with self._lock:
            if t_s < self._t:
                raise ValueError(f"simulated time cannot go back ({t_s} < {self._t})")
            self._t = t_s
