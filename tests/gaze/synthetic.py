"""Synthetic gaze traces with known events, in degrees, for the detector tests.

Each piece is physiologically shaped: fixations with tremor-like noise and slow drift,
saccades with a minimum-jerk position profile and main-sequence duration (21 ms +
2.2 ms/deg), an optional post-saccadic damped oscillation, constant-velocity pursuit,
and blinks as data loss.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from backend.gaze.labels import EventLabel


@dataclass
class Trace:
    rate_hz: float
    t: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    x: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    y: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    valid: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    truth: NDArray[np.int8] = field(default_factory=lambda: np.zeros(0, np.int8))
    noise_deg: float = 0.02
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    @property
    def pos(self) -> tuple[float, float]:
        """Where the eye is now: the last valid position (the eye keeps it through a blink)."""
        ok = np.flatnonzero(self.valid)
        return (float(self.x[ok[-1]]), float(self.y[ok[-1]])) if len(ok) else (0.0, 0.0)

    def _add(
        self, x: NDArray[np.float64], y: NDArray[np.float64], label: EventLabel, valid: bool = True
    ) -> None:
        n = len(x)
        start = len(self.t)
        self.t = np.concatenate([self.t, (start + np.arange(n)) / self.rate_hz])
        noise = self.rng.normal(0.0, self.noise_deg, (2, n)) if valid else np.zeros((2, n))
        self.x = np.concatenate([self.x, x + noise[0]])
        self.y = np.concatenate([self.y, y + noise[1]])
        self.valid = np.concatenate([self.valid, np.full(n, valid)])
        self.truth = np.concatenate([self.truth, np.full(n, int(label), np.int8)])

    def n(self, seconds: float) -> int:
        return max(1, int(round(seconds * self.rate_hz)))

    def fixation(self, seconds: float, drift_deg_s: float = 0.3) -> Trace:
        x0, y0 = self.pos
        n = self.n(seconds)
        walk = np.cumsum(self.rng.normal(0.0, drift_deg_s / np.sqrt(self.rate_hz), (2, n)), axis=1)
        self._add(x0 + walk[0], y0 + walk[1], EventLabel.FIXATION)
        return self

    def saccade(self, dx: float, dy: float, pso_deg: float = 0.0) -> Trace:
        x0, y0 = self.pos
        amp = float(np.hypot(dx, dy))
        n = self.n((21.0 + 2.2 * amp) * 1e-3)
        s = np.arange(1, n + 1) / n
        p = 10 * s**3 - 15 * s**4 + 6 * s**5  # minimum jerk
        self._add(x0 + dx * p, y0 + dy * p, EventLabel.SACCADE)
        if pso_deg > 0:
            m = self.n(0.02)
            k = np.arange(1, m + 1) / self.rate_hz
            wobble = pso_deg * np.sin(2 * np.pi * 40.0 * k) * np.exp(-k / 0.01)
            u = np.array([dx, dy]) / amp
            self._add(x0 + dx + u[0] * wobble, y0 + dy + u[1] * wobble, EventLabel.PSO)
        return self

    def pursuit(self, seconds: float, vx: float, vy: float) -> Trace:
        x0, y0 = self.pos
        k = np.arange(1, self.n(seconds) + 1) / self.rate_hz
        self._add(x0 + vx * k, y0 + vy * k, EventLabel.PURSUIT)
        return self

    def blink(self, seconds: float) -> Trace:
        n = self.n(seconds)
        self._add(np.full(n, np.nan), np.full(n, np.nan), EventLabel.BLINK, valid=False)
        return self


def free_viewing(rate_hz: float, seed: int = 0, seconds: float = 20.0) -> Trace:
    """Fixations and saccades of random size and direction, some PSOs, pursuits, blinks."""
    rng = np.random.default_rng(seed)
    tr = Trace(rate_hz, rng=rng)
    tr.fixation(0.3)
    while len(tr.t) < seconds * rate_hz:
        amp = rng.uniform(2.0, 15.0)
        ang = rng.uniform(0, 2 * np.pi)
        x0, y0 = tr.pos
        # Stay on a 30 x 20 deg screen.
        dx = float(np.clip(x0 + amp * np.cos(ang), -15, 15) - x0)
        dy = float(np.clip(y0 + amp * np.sin(ang), -10, 10) - y0)
        if np.hypot(dx, dy) < 1.0:
            dx = -x0
            dy = -y0
        tr.saccade(dx, dy, pso_deg=0.4 if rng.random() < 0.3 else 0.0)
        r = rng.random()
        if r < 0.2:
            v = rng.uniform(5.0, 15.0)
            a = rng.uniform(0, 2 * np.pi)
            tr.pursuit(rng.uniform(0.4, 0.8), v * np.cos(a), v * np.sin(a))
        elif r < 0.3:
            tr.fixation(0.15)
            tr.blink(rng.uniform(0.1, 0.3))
        tr.fixation(rng.uniform(0.2, 0.5))
    return tr
