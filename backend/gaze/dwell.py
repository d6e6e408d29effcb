"""Pupil-dispersion dwell detection, paper 000 sec. III.

"The threshold in the variance of the center-of-pupils detected was 15 pixels, and an
empirically chosen minimum dwell-time of 250 ms is required for motor a command to be
executed." The spread is measured per eye as the larger of the x and y ranges of the
pupil centres in the window (the dispersion of I-DT, in camera pixels), and the worse
eye decides: both eyes must hold still.

One fixation yields one command: after it fires, the detector waits for the spread to
break (or an eye to close) before it can fire again, so a long stare is not a stream
of commands (the Midas-touch problem).
"""

from __future__ import annotations

from collections import deque

from backend.gaze.events import Fixation
from backend.types import BinocularSample

_MAX_WINDOW_S = 60.0


class _SlidingRange:
    """Running max - min over a window that grows at the right and shrinks at the left.

    Monotonic deques give O(1) amortised updates, so a long stare costs no more per
    sample than a short one (the live path must stay well under a millisecond).
    """

    def __init__(self) -> None:
        self._lo: deque[tuple[int, float]] = deque()
        self._hi: deque[tuple[int, float]] = deque()

    def clear(self) -> None:
        self._lo.clear()
        self._hi.clear()

    def push(self, index: int, value: float) -> None:
        while self._lo and self._lo[-1][1] >= value:
            self._lo.pop()
        self._lo.append((index, value))
        while self._hi and self._hi[-1][1] <= value:
            self._hi.pop()
        self._hi.append((index, value))

    def drop_before(self, index: int) -> None:
        while self._lo and self._lo[0][0] < index:
            self._lo.popleft()
        while self._hi and self._hi[0][0] < index:
            self._hi.popleft()

    @property
    def range(self) -> float:
        return self._hi[0][1] - self._lo[0][1] if self._lo else 0.0


class DwellFixationDetector:
    """Streaming detector: feed every sample, get a ``Fixation`` once per dwell."""

    def __init__(self, max_dispersion_px: float = 15.0, min_duration_s: float = 0.25) -> None:
        if max_dispersion_px <= 0 or min_duration_s <= 0:
            raise ValueError("max_dispersion_px and min_duration_s must be positive")
        self.max_dispersion_px = max_dispersion_px
        self.min_duration_s = min_duration_s
        # (index, t_s, left x, left y, right x, right y) of the current dwell, oldest first.
        self._window: deque[tuple[int, float, float, float, float, float]] = deque()
        self._ranges = [_SlidingRange() for _ in range(4)]
        self._sums = [0.0, 0.0, 0.0, 0.0]
        self._index = 0
        self._fired = False

    def reset(self) -> None:
        self._window.clear()
        for r in self._ranges:
            r.clear()
        self._sums = [0.0, 0.0, 0.0, 0.0]
        self._fired = False

    @property
    def progress(self) -> float:
        """Fraction of the dwell time already held (0..1), for a progress display."""
        if len(self._window) < 2 or self._fired:
            return 0.0
        return min(1.0, (self._window[-1][1] - self._window[0][1]) / self.min_duration_s)

    def dispersion_px(self) -> float:
        return max(r.range for r in self._ranges)

    def update(self, sample: BinocularSample) -> Fixation | None:
        if not sample.both_valid:
            # A blink or a wink ends the dwell: the eye did not hold still.
            self.reset()
            return None
        self._index += 1
        values = (sample.left.x_px, sample.left.y_px, sample.right.x_px, sample.right.y_px)
        self._window.append((self._index, sample.t_s, *values))
        for r, s_i, v in zip(self._ranges, range(4), values, strict=True):
            r.push(self._index, v)
            self._sums[s_i] += v
        # Drop the oldest samples until the spread is within the threshold again; a
        # broken spread ends the fixation that fired, so the next one can fire.
        while self.dispersion_px() > self.max_dispersion_px and len(self._window) > 1:
            old = self._window.popleft()
            for i in range(4):
                self._sums[i] -= old[2 + i]
            for r in self._ranges:
                r.drop_before(self._window[0][0])
            self._fired = False
        # Bound memory on a very long stare; the spread is then judged over the last minute.
        while self._window[-1][1] - self._window[0][1] > _MAX_WINDOW_S:
            old = self._window.popleft()
            for i in range(4):
                self._sums[i] -= old[2 + i]
            for r in self._ranges:
                r.drop_before(self._window[0][0])
        if self._fired or self._window[-1][1] - self._window[0][1] < self.min_duration_s:
            return None
        self._fired = True
        n = len(self._window)
        mean = [v / n for v in self._sums]
        return Fixation(
            t_start_s=self._window[0][1],
            t_end_s=self._window[-1][1],
            left_px=(mean[0], mean[1]),
            right_px=(mean[2], mean[3]),
            dispersion_px=self.dispersion_px(),
        )
