"""Wink and blink detection from per-eye validity, paper 000 sec. III.

A wink is one eye closed for a configurable time (default 200-800 ms) while the other
stays open; both eyes closed together is a natural blink and is never a command.
Closure is read from the pupil detector: an eye whose pupil is not found is closed, and
so is one whose pupil diameter has collapsed below ``collapse_fraction`` of that eye's
open-eye baseline (a lid far enough down to hide most of the pupil, while the detector
still fits the sliver; the baseline is a slow running mean of the open eye's diameter,
so pupillary unrest and light changes move it). Isolated dropped frames of the open eye (data loss, ~1 % of frames) are tolerated as
long as the two eyes are never both lost for longer than ``max_both_lost_s``.
"""

from __future__ import annotations

import math

from backend.gaze.events import Blink, Eye, Wink
from backend.types import BinocularSample, PupilObs

_EYES: tuple[Eye, Eye] = ("left", "right")


class _Closure:
    """Bookkeeping of one eye's current closure."""

    __slots__ = ("start_s", "frames", "other_valid_frames", "spoiled")

    def __init__(self, start_s: float) -> None:
        self.start_s = start_s
        self.frames = 0
        self.other_valid_frames = 0
        self.spoiled = False


class WinkDetector:
    """Streaming: feed every sample; a ``Wink`` or ``Blink`` comes out when the eye reopens."""

    def __init__(
        self,
        min_duration_s: float = 0.2,
        max_duration_s: float = 0.8,
        min_open_eye_valid_fraction: float = 0.8,
        max_both_lost_s: float = 0.05,
        collapse_fraction: float = 0.5,
        baseline_time_constant_s: float = 2.0,
    ) -> None:
        if not 0 < min_duration_s < max_duration_s:
            raise ValueError("need 0 < min_duration_s < max_duration_s")
        self.min_duration_s = min_duration_s
        self.max_duration_s = max_duration_s
        self.min_open_eye_valid_fraction = min_open_eye_valid_fraction
        self.max_both_lost_s = max_both_lost_s
        if not 0.0 <= collapse_fraction < 1.0:
            raise ValueError("collapse_fraction must be in [0, 1)")
        self.collapse_fraction = collapse_fraction
        self.baseline_time_constant_s = baseline_time_constant_s
        self._baseline: list[float] = [math.nan, math.nan]
        self._last_open_t: list[float] = [math.nan, math.nan]
        self._closure: list[_Closure | None] = [None, None]
        self._both_lost_since: float | None = None
        self._blink_start: float | None = None

    def update(self, sample: BinocularSample) -> Wink | Blink | None:
        t = sample.t_s
        valid = (self._open(0, sample.left, t), self._open(1, sample.right, t))
        event: Wink | Blink | None = None
        if not valid[0] and not valid[1]:
            if self._both_lost_since is None:
                self._both_lost_since = t
            if t - self._both_lost_since > self.max_both_lost_s:
                # Both eyes shut: a blink, which spoils any wink in progress.
                for c in self._closure:
                    if c is not None:
                        c.spoiled = True
                if self._blink_start is None:
                    self._blink_start = self._both_lost_since
        else:
            if self._blink_start is not None:
                event = Blink(self._blink_start, t)
                self._blink_start = None
            self._both_lost_since = None
        for i in (0, 1):
            closure = self._closure[i]
            if not valid[i]:
                if closure is None:
                    closure = self._closure[i] = _Closure(t)
                closure.frames += 1
                closure.other_valid_frames += int(valid[1 - i])
                continue
            if closure is None:
                continue
            # The eye reopened: judge the closure.
            self._closure[i] = None
            duration = t - closure.start_s
            other_fraction = closure.other_valid_frames / max(closure.frames, 1)
            if (
                not closure.spoiled
                and self.min_duration_s <= duration <= self.max_duration_s
                and other_fraction >= self.min_open_eye_valid_fraction
            ):
                event = Wink(_EYES[i], closure.start_s, t)
        return event

    def _open(self, i: int, obs: PupilObs, t: float) -> bool:
        """Whether eye i is open: its pupil found and not collapsed; updates the baseline."""
        if not obs.valid:
            return False
        d = obs.diameter_px
        if not math.isfinite(d):
            return True  # a tracker without diameters: validity alone decides
        base = self._baseline[i]
        if math.isfinite(base) and d < self.collapse_fraction * base:
            return False
        if math.isfinite(base):
            alpha = 1.0 - math.exp(-max(t - self._last_open_t[i], 0.0) / self.baseline_time_constant_s)
            self._baseline[i] = base + alpha * (d - base)
        else:
            self._baseline[i] = d
        self._last_open_t[i] = t
        return True
