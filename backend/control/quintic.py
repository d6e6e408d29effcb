"""Fifth-order polynomial paths (paper 001 sec. II-B: the desired Cartesian position and velocity
"are generated with a fifth-order polynomial trajectory to avoid impulsive jerks").

Pure NumPy, unit-agnostic: positions in whatever unit the caller uses (the Panda simulation
uses metres), time in seconds.

- ``quintic_rest_to_rest``: the classic rest-to-rest quintic, s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5
  along the straight line from start to goal, zero velocity and acceleration at both ends.
  Its peak speed is 1.875 d / T (at tau = 1/2), its peak acceleration 10 / sqrt(3) d / T^2
  (at tau = 1/2 -+ sqrt(3)/6).
- ``QuinticPath``: the general quintic per axis from any (p0, v0, a0) to (p1, 0, 0), used when
  a new goal arrives mid-motion so the desired path stays C2 (no jump in desired velocity);
  ``QuinticPath.plan`` picks the shortest duration whose peak speed stays within a limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

# Peak speed and peak acceleration of the rest-to-rest quintic, per unit distance and duration.
PEAK_SPEED_FACTOR = 1.875  # v_max = 1.875 d / T
PEAK_ACCEL_FACTOR = 10.0 / math.sqrt(3.0)  # a_max = 5.7735 d / T^2


def rest_to_rest_duration_s(distance: float, max_speed: float, min_duration_s: float = 0.2) -> float:
    """Shortest rest-to-rest quintic duration [s] whose peak speed is ``max_speed``.

    ``distance`` and ``max_speed`` in the same length unit (per second). Never below
    ``min_duration_s``, so a tiny or zero move still has a finite, gentle profile.
    """
    if not (math.isfinite(distance) and distance >= 0.0):
        raise ValueError(f"distance {distance} must be finite and >= 0")
    if not (math.isfinite(max_speed) and max_speed > 0.0):
        raise ValueError(f"max_speed {max_speed} must be finite and > 0")
    return max(PEAK_SPEED_FACTOR * distance / max_speed, min_duration_s)


def quintic_rest_to_rest(
    start: npt.ArrayLike, goal: npt.ArrayLike, duration_s: float, t_s: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Position, velocity and acceleration at ``t_s`` (clamped to [0, duration_s]) of the
    rest-to-rest quintic from ``start`` to ``goal``."""
    p0 = np.asarray(start, dtype=np.float64)
    p1 = np.asarray(goal, dtype=np.float64)
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ValueError(f"duration_s {duration_s} must be finite and > 0")
    tau = min(max(t_s / duration_s, 0.0), 1.0)
    t2 = tau * tau
    t3 = t2 * tau
    s = t3 * (10.0 - 15.0 * tau + 6.0 * t2)
    ds = 30.0 * t2 * (1.0 - 2.0 * tau + t2) / duration_s
    dds = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2) / (duration_s * duration_s)
    d = p1 - p0
    return p0 + s * d, ds * d, dds * d


@dataclass(frozen=True)
class QuinticPath:
    """One quintic per axis, p(t) = sum c_k (t - t0)^k, from (p0, v0, a0) at t0 to (p1, 0, 0) at
    t0 + duration_s; before t0 it reports the start, after the end it holds the goal at rest.

    ``coeffs`` is (6, n): rows are c_0 .. c_5.
    """

    t0_s: float
    duration_s: float
    coeffs: FloatArray
    goal: FloatArray

    @staticmethod
    def between(
        t0_s: float,
        duration_s: float,
        p0: npt.ArrayLike,
        p1: npt.ArrayLike,
        v0: npt.ArrayLike | None = None,
        a0: npt.ArrayLike | None = None,
    ) -> QuinticPath:
        """The quintic from (p0, v0, a0) to (p1, 0, 0) in ``duration_s``; v0, a0 default to zero."""
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise ValueError(f"duration_s {duration_s} must be finite and > 0")
        start = np.asarray(p0, dtype=np.float64)
        goal = np.asarray(p1, dtype=np.float64)
        vel = np.zeros_like(start) if v0 is None else np.asarray(v0, dtype=np.float64)
        acc = np.zeros_like(start) if a0 is None else np.asarray(a0, dtype=np.float64)
        if not (np.all(np.isfinite(start)) and np.all(np.isfinite(goal))):
            raise ValueError("quintic start and goal must be finite")
        T = duration_s
        h = goal - start - vel * T - 0.5 * acc * T * T
        dv = -vel - acc * T  # final velocity 0 minus what the first three terms give
        da = -acc
        # Solve [T^3 T^4 T^5; 3T^2 4T^3 5T^4; 6T 12T^2 20T^3] c345 = [h, dv, da]
        c3 = (20.0 * h - 8.0 * dv * T + da * T * T) / (2.0 * T**3)
        c4 = (-30.0 * h + 14.0 * dv * T - 2.0 * da * T * T) / (2.0 * T**4)
        c5 = (12.0 * h - 6.0 * dv * T + da * T * T) / (2.0 * T**5)
        coeffs = np.vstack([start, vel, 0.5 * acc, c3, c4, c5])
        return QuinticPath(float(t0_s), float(T), coeffs, goal.copy())

    @staticmethod
    def plan(
        t0_s: float,
        p0: npt.ArrayLike,
        p1: npt.ArrayLike,
        max_speed: float,
        v0: npt.ArrayLike | None = None,
        a0: npt.ArrayLike | None = None,
        min_duration_s: float = 0.2,
    ) -> QuinticPath:
        """The shortest such quintic (to within 3 %) whose peak speed is at most ``max_speed``
        (or the initial speed, when that is already higher: the path then only slows down).

        From rest the duration is the closed form 1.875 d / v. With an initial velocity and
        acceleration the peak speed is not monotonic in the duration (a long path lets the initial
        motion carry it far out before it turns back), so durations from a floor up to 20 times the
        rest-to-rest one are scanned (3 % apart) and the first that passes a dense check of the
        speed profile is taken. An initial acceleration along a near-limit velocity can make every
        duration overshoot; the path then starts from (p0, v0, 0) instead: continuous in position
        and velocity, with a step in desired acceleration. Failing both, the lowest peak wins.
        """
        start = np.asarray(p0, dtype=np.float64)
        goal = np.asarray(p1, dtype=np.float64)
        dist = float(np.linalg.norm(goal - start))
        t_rest = rest_to_rest_duration_s(dist, max_speed, min_duration_s)
        moving_v = v0 is not None and bool(np.any(np.asarray(v0) != 0.0))
        moving_a = a0 is not None and bool(np.any(np.asarray(a0) != 0.0))
        if not (moving_v or moving_a):
            return QuinticPath.between(t0_s, t_rest, start, goal)
        speed0 = float(np.linalg.norm(np.asarray(v0, dtype=np.float64))) if v0 is not None else 0.0
        limit = max(max_speed, speed0) * 1.0001
        # A moving start can need less time than from rest (it already has speed): start lower.
        t_floor = max(min_duration_s, 0.3 * t_rest)
        n_scan = int(math.log(20.0 / 0.3) / math.log(1.03)) + 1
        best: QuinticPath | None = None
        best_peak = math.inf
        for acc in (a0, None) if moving_a else (None,):
            for k in range(n_scan):
                path = QuinticPath.between(t0_s, t_floor * 1.03**k, start, goal, v0, acc)
                peak = path.peak_speed()
                if peak <= limit:
                    return path
                if peak < best_peak:
                    best, best_peak = path, peak
        assert best is not None
        return best

    @property
    def t_end_s(self) -> float:
        return self.t0_s + self.duration_s

    def sample(self, t_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position, velocity, acceleration at ``t_s``."""
        c = self.coeffs
        if t_s >= self.t_end_s:
            z = np.zeros_like(self.goal)
            return self.goal.copy(), z, z.copy()
        u = max(t_s - self.t0_s, 0.0)
        pos = c[0] + u * (c[1] + u * (c[2] + u * (c[3] + u * (c[4] + u * c[5]))))
        vel = c[1] + u * (2.0 * c[2] + u * (3.0 * c[3] + u * (4.0 * c[4] + u * 5.0 * c[5])))
        acc = 2.0 * c[2] + u * (6.0 * c[3] + u * (12.0 * c[4] + u * 20.0 * c[5]))
        return pos, vel, acc

    def peak_speed(self, n: int = 200) -> float:
        """Largest |velocity| over the path, checked at ``n`` + 1 evenly spaced times."""
        c = self.coeffs
        u = np.linspace(0.0, self.duration_s, n + 1)[:, None]
        vel = c[1] + u * (2.0 * c[2] + u * (3.0 * c[3] + u * (4.0 * c[4] + u * 5.0 * c[5])))
        return float(np.max(np.linalg.norm(vel, axis=1)))
