"""Fixed-rate loops, one thread each; the asyncio loop never touches a device.

A loop calls ``tick()`` at its rate. An exception in ``tick`` is logged, counted and
handed to ``on_failure`` (which stops the arm); after ``max_consecutive_failures`` in a
row the loop gives up and reports itself failed rather than spinning on a dead device.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

log = logging.getLogger(__name__)


class FixedRateLoop:
    def __init__(
        self,
        name: str,
        rate_hz: float,
        tick: Callable[[], None],
        on_failure: Callable[[BaseException], None] | None = None,
        max_consecutive_failures: int = 50,
    ) -> None:
        if rate_hz <= 0:
            raise ValueError("rate_hz must be positive")
        self.name = name
        self.period_s = 1.0 / rate_hz
        self._tick = tick
        self._on_failure = on_failure
        self._max_failures = max_consecutive_failures
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.failures = 0
        self.last_error: str = ""
        self.ticks = 0
        self.failed = False

    def start(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self.failed = False
        self._thread = threading.Thread(target=self._run, name=f"vergence-{self.name}", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.warning("loop %s did not stop within %.1f s", self.name, timeout_s)
        self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        next_t = time.monotonic()
        consecutive = 0
        while not self._stop.is_set():
            try:
                self._tick()
                self.ticks += 1
                consecutive = 0
            except Exception as exc:  # a device loop must not die silently
                consecutive += 1
                self.failures += 1
                self.last_error = f"{type(exc).__name__}: {exc}"
                log.exception("loop %s failed", self.name)
                if self._on_failure is not None:
                    try:
                        self._on_failure(exc)
                    except Exception:
                        log.exception("failure handler of loop %s failed", self.name)
                if consecutive >= self._max_failures:
                    self.failed = True
                    log.error("loop %s gave up after %d consecutive failures", self.name, consecutive)
                    return
            next_t += self.period_s
            delay = next_t - time.monotonic()
            if delay < -self.period_s:
                # Fell behind (machine busy): do not try to catch up with a burst.
                next_t = time.monotonic()
            elif delay > 0:
                self._stop.wait(delay)
