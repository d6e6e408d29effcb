"""Paper 000's fixation command from binocular pupil samples, on the event layer.

"The threshold in the variance of the center-of-pupils detected was 15 pixels, and an
empirically chosen minimum dwell-time of 250 ms is required for a motor command to be
executed" (paper 000 sec. III). Each eye's pupil goes through the ``dwell`` detector
(per-axis range <= 15 px over >= 250 ms); a sample is a fixation when it is one in both
eyes (both must hold still: a vergence change moves the pupils apart and is a new depth,
not the same fixation). The ``DwellSelector`` turns each joint run into one command,
so a long stare is one command, not a stream of them (Midas touch).
"""

from __future__ import annotations

from collections import deque

from backend.gaze.detection import DetectorConfig, DwellParams, StreamingDetector, Units
from backend.gaze.events import Fixation
from backend.gaze.groups import DwellSelector
from backend.gaze.labels import EventLabel
from backend.types import BinocularSample


class BinocularDwellDetector:
    """Streaming: feed every sample, get a ``Fixation`` once per dwell."""

    def __init__(self, rate_hz: float, max_dispersion_px: float = 15.0, min_duration_s: float = 0.25) -> None:
        if max_dispersion_px <= 0 or min_duration_s <= 0:
            raise ValueError("max_dispersion_px and min_duration_s must be positive")
        self.rate_hz = rate_hz
        self.max_dispersion_px = max_dispersion_px
        self.min_duration_s = min_duration_s
        config = DetectorConfig(
            "dwell",
            rate_hz,
            Units.pixels(),
            DwellParams(spread=max_dispersion_px, dwell_ms=min_duration_s * 1e3),
        )
        self._eyes = (StreamingDetector(config), StreamingDetector(config))
        self._final: tuple[deque[int], deque[int]] = (deque(), deque())
        self._samples: deque[BinocularSample] = deque(maxlen=self._eyes[0].max_delay_samples * 2)
        self._first_index = 0
        self._next = 0
        self._selector = DwellSelector(rate_hz, min_duration_s, max_dispersion_px)
        # The joint fixation run so far; a selection spans at most the dwell's samples.
        self._run: deque[BinocularSample] = deque(maxlen=2 * config.samples(min_duration_s * 1e3) + 2)

    @property
    def progress(self) -> float:
        """Fraction of the dwell time held so far (0..1), for a progress display."""
        return max(self._selector.progress, min(self._eyes[0].dwell_progress, self._eyes[1].dwell_progress))

    def update(self, sample: BinocularSample) -> Fixation | None:
        if len(self._samples) == self._samples.maxlen:
            self._first_index += 1
        self._samples.append(sample)
        for eye, obs, final in zip(self._eyes, (sample.left, sample.right), self._final, strict=True):
            for _, label in eye.push(sample.t_s, obs.x_px, obs.y_px, obs.valid):
                final.append(label)
        fixation: Fixation | None = None
        while self._final[0] and self._final[1]:
            both = (
                self._final[0].popleft() == EventLabel.FIXATION
                and self._final[1].popleft() == EventLabel.FIXATION
            )
            index = self._next
            self._next += 1
            s = self._samples[index - self._first_index]
            label = EventLabel.FIXATION if both else EventLabel.SACCADE
            mx = 0.5 * (s.left.x_px + s.right.x_px)
            my = 0.5 * (s.left.y_px + s.right.y_px)
            if both:
                self._run.append(s)
            else:
                self._run.clear()
            chosen = self._selector.update(index, label, s.t_s, mx, my)
            if chosen is not None:
                run = list(self._run)[-(chosen.end_index - chosen.start_index) :]
                n = len(run)
                fixation = Fixation(
                    t_start_s=chosen.start_s,
                    t_end_s=chosen.end_s,
                    left_px=(sum(r.left.x_px for r in run) / n, sum(r.left.y_px for r in run) / n),
                    right_px=(sum(r.right.x_px for r in run) / n, sum(r.right.y_px for r in run) / n),
                    dispersion_px=max(
                        max(r.left.x_px for r in run) - min(r.left.x_px for r in run),
                        max(r.left.y_px for r in run) - min(r.left.y_px for r in run),
                        max(r.right.x_px for r in run) - min(r.right.x_px for r in run),
                        max(r.right.y_px for r in run) - min(r.right.y_px for r in run),
                    ),
                )
        return fixation
